"""The Vantage services: segmenter, viewpoint, dispatcher, robot bridge."""
