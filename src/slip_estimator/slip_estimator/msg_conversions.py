"""Conversions between the estimation core's objects and slip_msgs messages (no rclpy).

LocalInformation <-> slip_msgs/LocalInformation (only the independent entries of each symmetric
block travel), {patch: PatchModel} <-> slip_msgs/SlipModel.
"""
from __future__ import annotations

import array
import json
from functools import lru_cache
from typing import Any, Optional

import numpy as np

from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import NUM_BINS
from slip_estimator.information import NUM_OUTPUTS, LocalInformation, PatchInformation
from slip_estimator.instantaneous import InstantaneousFeatureMap, InstantaneousSlipModel, features_from_dict
from slip_estimator.position_map import PositionFeatureMap
from slip_estimator.slip_map import PatchModel
from slip_msgs.msg import LocalInformation as LocalInformationMsg
from slip_msgs.msg import PatchInformation as PatchInformationMsg
from slip_msgs.msg import PatchModel as PatchModelMsg
from slip_msgs.msg import SlipModel as SlipModelMsg

SPATIAL_FEATURES = (PositionFeatureMap, InstantaneousFeatureMap)   # what spatial_map describes


def _doubles(values: Any) -> array.array:
    """A float64[] field's value from an array: the generated setter takes an array.array as it
    is, where a list is checked element by element in Python (35,805 entries for the
    position-aware map's information)."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def _counts(values: Any) -> array.array:
    """A uint32[] field's value from non-negative integer counts (as ``_doubles``)."""
    counts = np.asarray(values)
    if counts.size and (counts.min() < 0 or counts.max() > np.iinfo(np.uint32).max):
        raise ValueError("counts must be in [0, 2^32 - 1]")
    out = array.array("I")
    out.frombytes(np.ascontiguousarray(counts, dtype=np.uint32).tobytes())
    return out


@lru_cache(maxsize=32)
def _triangle_indices(p: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices in three p x p blocks (3, p, p) of each block's upper triangle, row-major
    (numpy.triu_indices order) block after block, and of the mirror of each of those entries."""
    iu, ju = np.triu_indices(p)
    offsets = (np.arange(NUM_OUTPUTS) * p * p)[:, None]
    return (offsets + iu * p + ju).ravel(), (offsets + ju * p + iu).ravel()


def pack_upper(F: np.ndarray) -> np.ndarray:
    """(3, p, p) symmetric blocks -> 3 * p(p+1)/2 upper-triangle entries, row-major per block."""
    F = np.asarray(F, dtype=float)
    if F.ndim != 3 or F.shape != (NUM_OUTPUTS, F.shape[1], F.shape[1]):
        raise ValueError(f"F must be (3, p, p), got {F.shape}")
    return F.reshape(-1)[_triangle_indices(F.shape[1])[0]]


def unpack_upper(flat: np.ndarray, p: int) -> np.ndarray:
    flat = np.asarray(flat, dtype=float)
    m = p * (p + 1) // 2
    if flat.size != NUM_OUTPUTS * m:
        raise ValueError(f"information_upper has {flat.size} entries, expected {NUM_OUTPUTS * m} for p = {p}")
    upper, mirror = _triangle_indices(p)
    F = np.zeros(NUM_OUTPUTS * p * p)
    F[upper] = flat
    F[mirror] = flat                      # the lower triangle (the diagonal again, unchanged)
    return F.reshape(NUM_OUTPUTS, p, p)


def _put_features(msg: Any, features: Any) -> None:
    """The feature fields of LocalInformation / SlipModel: the wheel FeatureMap, and for a
    position-aware map the whole PositionFeatureMap (or, for the information of the
    map with the wheel-history terms, the InstantaneousFeatureMap) as JSON in spatial_map."""
    spatial = isinstance(features, SPATIAL_FEATURES)
    wheel = features.wheel if spatial else features
    msg.feature_set, msg.degree = wheel.kind, int(wheel.degree)
    msg.input_offset = [float(v) for v in wheel.offset]
    msg.input_scale = [float(v) for v in wheel.scale]
    msg.spatial_map = json.dumps(features.to_dict(), sort_keys=True) if spatial else ""


def local_information_to_msg(info: LocalInformation, features: Any,
                             irls_iteration: int = 0) -> LocalInformationMsg:
    msg = LocalInformationMsg()
    msg.robot, msg.fit_index, msg.irls_iteration = int(info.robot), int(info.fit_index), int(irls_iteration)
    _put_features(msg, features)
    for patch in sorted(info.patches):
        pi = info.patches[patch]
        m = PatchInformationMsg()
        m.patch, m.num_samples, m.num_features = int(patch), int(pi.num_samples), int(pi.num_features)
        m.information_upper = _doubles(pack_upper(pi.F))
        m.information_vector = _doubles(pi.a.ravel())
        if pi.input_range is not None:
            m.input_range = [float(v) for v in pi.input_range.ravel()]
        if pi.histogram is not None:
            m.residual_histogram = _counts(pi.histogram.ravel())
        msg.patches.append(m)
    return msg


MAX_DEGREE = 6   # the estimator's 'degree' range; p grows as degree^2, so bound it before use
# a position-aware map's P (154 for the default 6 x 6 hats); bounded before any (3, P, P)
# block is allocated, as the token codec's PhysicalBounds.max_features
MAX_POSITION_FEATURES = 256


def msg_to_features(msg) -> Any:
    """The FeatureMap of a message, or its PositionFeatureMap (InstantaneousFeatureMap) when
    spatial_map is set; ValueError when malformed or out of bounds."""
    if not 1 <= int(msg.degree) <= MAX_DEGREE:
        raise ValueError(f"degree {msg.degree} outside 1..{MAX_DEGREE}")
    wheel = FeatureMap(msg.feature_set, int(msg.degree), tuple(msg.input_offset), tuple(msg.input_scale))
    spec = getattr(msg, "spatial_map", "")
    if not spec:
        return wheel
    try:
        features = features_from_dict(json.loads(spec))
    except (ValueError, TypeError, AttributeError) as exc:
        raise ValueError(f"spatial_map: {exc}".splitlines()[0]) from None
    if features.wheel.to_dict() != wheel.to_dict():
        raise ValueError("spatial_map's wheel features differ from the message's feature fields")
    if features.num_features > MAX_POSITION_FEATURES:
        raise ValueError(f"spatial_map has P = {features.num_features} > {MAX_POSITION_FEATURES}")
    return features


def msg_to_local_information(msg: LocalInformationMsg) -> tuple[LocalInformation, FeatureMap, int]:
    """Decode and validate; raises ValueError on inconsistent or non-finite content."""
    features = msg_to_features(msg)
    p = features.num_features
    patches: dict[int, PatchInformation] = {}
    for m in msg.patches:
        if int(m.num_features) != p:
            raise ValueError(f"patch {m.patch}: num_features {m.num_features} != {p}")
        a = np.asarray(m.information_vector, dtype=float)
        if a.size != NUM_OUTPUTS * p:
            raise ValueError(f"patch {m.patch}: information_vector has {a.size} entries, expected {NUM_OUTPUTS * p}")
        F = unpack_upper(m.information_upper, p)
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(a))):
            raise ValueError(f"patch {m.patch}: non-finite information")
        if int(m.patch) in patches:
            raise ValueError(f"patch {m.patch} appears twice")
        hist = None
        if len(m.residual_histogram):
            if len(m.residual_histogram) != NUM_OUTPUTS * NUM_BINS:
                raise ValueError(f"patch {m.patch}: residual_histogram has {len(m.residual_histogram)} "
                                 f"entries, expected {NUM_OUTPUTS * NUM_BINS}")
            hist = np.asarray(m.residual_histogram, dtype=np.int64).reshape(NUM_OUTPUTS, NUM_BINS)
        rng = np.asarray(m.input_range, dtype=float).reshape(2, 2)
        if not np.all(np.isfinite(rng)):
            raise ValueError(f"patch {m.patch}: non-finite input_range")
        patches[int(m.patch)] = PatchInformation(F, a.reshape(NUM_OUTPUTS, p), int(m.num_samples),
                                                 hist, rng if int(m.num_samples) > 0 else None)
    return LocalInformation(int(msg.robot), int(msg.fit_index), patches), features, int(msg.irls_iteration)


def patch_models_to_msg(models: dict[int, PatchModel], features: Any, *, robot: int,
                        round_id: int, update: int, irls_iteration: int, contributors, skipped,
                        scales: dict[int, np.ndarray] | None = None,
                        condition: dict[int, float] | None = None,
                        instantaneous: tuple[InstantaneousFeatureMap, np.ndarray] | None = None,
                        converged: bool = False) -> SlipModelMsg:
    """``instantaneous``: (features, theta (3, P_i)) of the model of the instantaneous slip;
    ``converged``: the update's rounds end with this model."""
    msg = SlipModelMsg()
    msg.robot, msg.round, msg.irls_iteration = int(robot), int(round_id), int(irls_iteration)
    msg.converged = bool(converged)
    msg.update = int(update)
    _put_features(msg, features)
    msg.contributors = [int(c) for c in contributors]
    msg.skipped = [int(s) for s in skipped]
    for patch in sorted(models):
        model = models[patch]
        m = PatchModelMsg()
        m.patch, m.valid, m.num_samples = int(patch), True, int(model.num_samples)
        m.num_features = int(features.num_features)
        m.coefficients = _doubles(model.theta.ravel())
        m.input_min = [float(model.input_range[0, 0]), float(model.input_range[1, 0])]
        m.input_max = [float(model.input_range[0, 1]), float(model.input_range[1, 1])]
        m.condition_number = float((condition or {}).get(patch, 0.0))
        scale = (scales or {}).get(patch)
        if scale is not None:
            m.residual_scale = [float(v) for v in scale]
        msg.patches.append(m)
    if instantaneous is not None:
        fi, theta = instantaneous
        msg.instantaneous_map = json.dumps(fi.to_dict(), sort_keys=True)
        msg.instantaneous_coefficients = _doubles(np.ravel(theta))
    return msg


def msg_to_instantaneous_model(msg: SlipModelMsg) -> Optional[InstantaneousSlipModel]:
    """The model of the instantaneous slip a SlipModel carries, or None; its input
    range is the map's (patch 0). Raises ValueError when malformed."""
    if not msg.instantaneous_map:
        return None
    try:
        features = InstantaneousFeatureMap.from_dict(json.loads(msg.instantaneous_map))
    except (ValueError, TypeError, AttributeError) as exc:
        raise ValueError(f"instantaneous_map: {exc}".splitlines()[0]) from None
    if features.num_features > MAX_POSITION_FEATURES:
        raise ValueError(f"instantaneous_map has P = {features.num_features} > {MAX_POSITION_FEATURES}")
    theta = np.asarray(msg.instantaneous_coefficients, dtype=float)
    if theta.size != NUM_OUTPUTS * features.num_features:
        raise ValueError(f"instantaneous_coefficients has {theta.size} entries, expected "
                         f"{NUM_OUTPUTS * features.num_features}")
    base = [m for m in msg.patches if m.valid and int(m.patch) == 0]
    if not base:
        raise ValueError("an instantaneous model needs the map's valid patch 0 (its input range)")
    m = base[0]
    rng = np.array([[m.input_min[0], m.input_max[0]], [m.input_min[1], m.input_max[1]]], dtype=float)
    return InstantaneousSlipModel(theta.reshape(NUM_OUTPUTS, -1), features, rng, int(m.num_samples))


def msg_to_patch_models(msg: SlipModelMsg) -> dict[int, PatchModel]:
    """Valid patches of a SlipModel message as PatchModel objects; raises ValueError when malformed."""
    features = msg_to_features(msg)
    p = features.num_features
    models: dict[int, PatchModel] = {}
    for m in msg.patches:
        if not m.valid:
            continue
        theta = np.asarray(m.coefficients, dtype=float)
        if theta.size != NUM_OUTPUTS * p:
            raise ValueError(f"patch {m.patch}: {theta.size} coefficients, expected {NUM_OUTPUTS * p}")
        rng = np.array([[m.input_min[0], m.input_max[0]], [m.input_min[1], m.input_max[1]]], dtype=float)
        models[int(m.patch)] = PatchModel(int(m.patch), theta.reshape(NUM_OUTPUTS, p), features, rng,
                                          int(m.num_samples))
    return models


def msg_to_scales(msg: SlipModelMsg) -> dict[int, np.ndarray]:
    """Agreed residual scales of the valid patches that have one (all entries > 0)."""
    out = {}
    for m in msg.patches:
        s = np.asarray(m.residual_scale, dtype=float)
        if m.valid and np.all(np.isfinite(s)) and np.all(s > 0):
            out[int(m.patch)] = s
    return out
