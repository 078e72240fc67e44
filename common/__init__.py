"""Shared models, geometry and adapters of Vantage; depends on no service."""
