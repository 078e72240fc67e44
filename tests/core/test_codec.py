"""The generic blob codec on real stage outputs of a bundled part: exact round trips (dtypes,
shapes, Python types), stable bytes, the views' recorded layout, and clear refusals."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pytest

from common.arrays import unpack_arrays
from common.camera import CameraModel
from common.models import PlanSettings
from common.raycast import RayCaster
from common.sampling import SurfaceSample
from core.codec import Stacked, decode, decode_list, encode, encode_list
from core.parts import bundled_parts
from core.pipeline import (
    cover_sample_stage,
    cover_shard_stage,
    fov_stage,
    planar_stage,
    sample_stage,
    views_stage,
)
from core.segmentation.fov import PatchSegmentation
from core.segmentation.planar import PlanarSegmentation
from core.viewpoints.coverage_plan import RegionCover
from core.viewpoints.occlusion import PlacedView

CAM = CameraModel.preset("paper")
PAPER = PlanSettings(points_per_fov=40, verify_points_per_mm2=4)
#: Four small regions, so one cover shard is quick.
COVER = PlanSettings(method="cover", cover_region_mm2=500, verify_points_per_mm2=2)
VIEWS = Stacked(
    PlacedView,
    ragged="members",
    names={"position": "positions", "direction": "directions", "theta_rad": "theta"},
)


@pytest.fixture(scope="module")
def paper() -> dict[str, Any]:
    """The paper method's stage outputs for the cylinder: sample, planar, patch 0, its views."""
    mesh = bundled_parts()["cylinder"].load()
    sample = sample_stage(mesh, CAM, PAPER)
    planar = planar_stage(sample, CAM, PAPER)
    patch = fov_stage(sample, planar, 0, CAM, PAPER)
    caster = RayCaster.for_mesh(mesh)
    views = views_stage(caster, sample, planar, 0, patch, CAM, PAPER)
    return {"sample": sample, "planar": planar, "patch": patch, "views": views}


@pytest.fixture(scope="module")
def region() -> RegionCover:
    """The cover method's shard 0 of the cylinder."""
    mesh = bundled_parts()["cylinder"].load()
    sample = cover_sample_stage(mesh, CAM, COVER)
    return cover_shard_stage(mesh, RayCaster.for_mesh(mesh), sample, 0, CAM, COVER)


def _types(value: object) -> list[type]:
    """The types of a tuple's items or a dict's values (what JSON could have changed)."""
    items = value.values() if isinstance(value, dict) else value
    return [type(item) for item in items] if isinstance(value, tuple | dict) else []


def _assert_same(got: object, want: object) -> None:
    """Equal field by field, arrays with the same dtype and shape, the rest of the same type."""
    assert type(got) is type(want)
    for field in dataclasses.fields(want):
        a, b = getattr(got, field.name), getattr(want, field.name)
        assert type(a) is type(b), field.name
        if isinstance(b, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape, field.name
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b and _types(a) == _types(b), field.name


@pytest.mark.parametrize(
    ("name", "kind"),
    [("sample", SurfaceSample), ("planar", PlanarSegmentation), ("patch", PatchSegmentation)],
)
def test_paper_stage_outputs_round_trip_exactly(paper, name, kind) -> None:
    data = encode(paper[name])
    back = decode(data, kind)
    _assert_same(back, paper[name])
    assert encode(back) == data  # stable bytes, so stable content addresses


def test_a_region_cover_round_trips_exactly(region) -> None:
    data = encode(region)
    back = decode(data, RegionCover)
    _assert_same(back, region)
    assert isinstance(back.counts, dict) and back.counts
    assert encode(back) == data


def test_a_list_of_views_round_trips_exactly(paper) -> None:
    views = paper["views"]
    assert len(views) > 1
    data = encode_list(views, VIEWS)
    back = decode_list(data, VIEWS)
    assert len(back) == len(views)
    for got, want in zip(back, views, strict=True):
        assert type(got.theta_rad) is float and type(got.hidden) is int
        np.testing.assert_array_equal(got.position, want.position)
        np.testing.assert_array_equal(got.direction, want.direction)
        np.testing.assert_array_equal(got.members, want.members)
        assert got.members.dtype == want.members.dtype
        assert (got.theta_rad, got.hidden) == (want.theta_rad, want.hidden)
    assert encode_list(back, VIEWS) == data


def test_the_views_blob_keeps_its_recorded_layout(paper) -> None:
    # the names and dtypes the fov shard's blobs had before the codec, so recorded audit
    # trails still replay to the same hashes
    views = paper["views"]
    arrays, meta = unpack_arrays(encode_list(views, VIEWS))
    assert meta == {}
    assert set(arrays) == {"positions", "directions", "theta", "hidden", "sizes", "members"}
    assert arrays["positions"].shape == (len(views), 3)
    assert arrays["theta"].dtype == np.float64 and arrays["hidden"].dtype == np.int64
    assert arrays["sizes"].tolist() == [len(v.members) for v in views]
    assert len(arrays["members"]) == sum(len(v.members) for v in views)


def test_an_empty_list_round_trips() -> None:
    assert decode_list(encode_list([], VIEWS), VIEWS) == []


def test_a_ragged_field_of_equal_lengths_stays_ragged() -> None:
    views = [
        PlacedView(np.zeros(3), np.ones(3), np.array([i], dtype=np.int64), 0.5, 0) for i in range(2)
    ]
    back = decode_list(encode_list(views, VIEWS), VIEWS)
    assert [v.members.tolist() for v in back] == [[0], [1]]


@dataclass(frozen=True)
class _Tagged:
    labels: np.ndarray
    kind: Literal["a", "b"]
    pair: tuple[int, float]
    weights: dict[str, float]
    flag: bool


def test_literals_fixed_tuples_dicts_and_bools_round_trip() -> None:
    value = _Tagged(np.arange(3), "b", (2, 0.5), {"x": 1.5}, True)
    back = decode(encode(value), _Tagged)
    assert (back.kind, back.pair, back.weights, back.flag) == ("b", (2, 0.5), {"x": 1.5}, True)
    assert type(back.pair[0]) is int and type(back.pair[1]) is float


@dataclass(frozen=True)
class _Unsupported:
    labels: np.ndarray
    names: set[str]


def test_an_unsupported_field_type_is_refused() -> None:
    with pytest.raises(TypeError, match=r"_Unsupported\.names: cannot encode a field of type"):
        encode(_Unsupported(np.arange(2), {"a"}))
    with pytest.raises(TypeError, match=r"_Unsupported\.names: cannot encode a field of type"):
        decode(encode(_Tagged(np.arange(3), "a", (1, 1.0), {}, False)), _Unsupported)


def test_a_value_that_does_not_fit_its_type_is_refused() -> None:
    with pytest.raises(TypeError, match=r"_Tagged\.labels must be a numpy array, got list"):
        encode(_Tagged([1, 2], "a", (1, 1.0), {}, False))
    with pytest.raises(TypeError, match=r"_Tagged\.kind must be"):
        encode(_Tagged(np.arange(2), "c", (1, 1.0), {}, False))


def test_only_dataclasses_are_encoded() -> None:
    with pytest.raises(TypeError, match="is not a dataclass"):
        encode(object())


def test_a_blob_of_another_kind_is_refused(paper) -> None:
    with pytest.raises(ValueError, match=r"PlanarSegmentation\.searched_k must be"):
        decode(encode(paper["patch"]), PlanarSegmentation)
