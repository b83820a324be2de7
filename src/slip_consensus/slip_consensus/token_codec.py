"""Wire format of the ring token (seed section II-A "Communication System", section III-C).

The seed passes "a JSON message containing its local estimation, identified by the robot's
unique ID" around the ring. This module fixes that message: schema ``"slip-token"``, version 1.

Top-level object (canonical JSON: sorted keys, no spaces, ASCII, floats written with ``repr``
so that ``decode(encode(x))`` is bit-exact)::

    schema    "slip-token"
    version   1
    kind      "collect" (first pass) | "distribute" (second pass) | "ack" | "nack" | "hello"
    round     int >= 0, increasing per originator
    origin    robot id that started the round (the round leader)
    hop       int >= 0, forwards so far (the leader's first send is hop 1)
    to        recipient robot id (signed, so a captured message cannot be replayed to another robot)
    sender    robot id of the robot that sent this copy
    ring      [robot ids], the robots still in the round, in ring order, leader first
    skipped   [robot ids] dropped from the ring during the first pass (did not answer)
    estimates {"<robot id>": {"fit_index": int,
                              "patches": {"<patch id>": {"n": int,
                                                         "F": [3 lists of p(p+1)/2],
                                                         "a": [3 lists of p],
                                                         "histogram": [3 lists of ints],
                                                         "input_range": [[2], [2]]}}}}
              (histogram and input_range optional: PatchInformation's |residual| counts per
              output and wheel-speed range, used by slip_estimator.fleet_irls)
    of        (ack / nack only) the kind being answered: "collect" | "distribute"
    meta      (optional) {"features": feature-set name, "p": features per block}
    hmac      (when a key is configured) HMAC-SHA256 hex of the canonical JSON of all other fields

F carries, per output block (beta_l, beta_r, alpha), only the independent entries of the
symmetric p x p block: the upper triangle, row-major (``numpy.triu_indices`` order). The
upper triangle is authoritative; the decoder mirrors it. So a patch costs 3 p(p+1)/2 + 3 p
numbers (105 for the seed's p = 7, docs/model.md section 9; 195 for the full cubic p = 10).

Control kinds: "ack" acknowledges one hop; "nack" answers a "distribute" whose set differs from
the one the receiver already accepted for that round (it carries the accepted set) or, with an
empty ring, refuses a stale round; "hello" announces a robot (hop 0) or answers one (hop 1),
``round`` carrying the last round id the sender knows from the robot it talks to.

Validation (``decode_token``) is strict and fails with ``TokenError(kind, message)``, kind one of
``ERROR_KINDS``. The order is: size (before parsing), JSON syntax, duplicate object keys,
NaN/Infinity literals and float overflow, schema name, version, signature, field layout,
robot ids, physical bounds, stale round. Physical bounds (``PhysicalBounds``), which hold
for any weighted normal equations F = X'WX, a = X'Wy with 0 <= w <= max_weight,
|x| <= max_feature_abs, |y| <= max_target_abs over n samples:

    0 <= n <= max_samples
    F_jj >= 0                                    (diagonal of X'WX)
    |F_jk| <= n * max_weight * max_feature_abs^2
    |a_j|  <= n * max_weight * max_feature_abs * max_target_abs
    |F_jk| <= sqrt(F_jj F_kk) (1 + psd_rtol)      (Cauchy-Schwarz: 2 x 2 minors of a PSD block)

so n = 0 forces an all-zero patch. Histogram counts and each output's total lie in [0, n];
an input range has min <= max and |w| <= max_feature_abs. The defaults are loose on purpose
(seed IRLS weights reach 1 / 1e-10, unscaled cubic features of wheel speeds reach 11^3): they
catch garbage and unit errors, not a bad fit.

Signing: the MAC is computed over the canonical text; a receiver with a key removes the
',"hmac":"<hex>"' member from the received text, checks the MAC over the rest and parses only
those authenticated bytes (no re-encoding). The HMAC key never appears in an exception or a repr.
"""
from __future__ import annotations

import hashlib
import hmac as _hmac
import json
import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Iterable, Mapping, Optional, Union

import numpy as np

from slip_estimator.information import NUM_OUTPUTS, LocalInformation, PatchInformation

SCHEMA = "slip-token"
VERSION = 1
KINDS = ("collect", "distribute", "ack", "nack", "hello")
DATA_KINDS = ("collect", "distribute")  # kinds that carry a round's payload and are acknowledged
ERROR_KINDS = ("too_large", "bad_json", "duplicate", "non_finite", "schema", "version",
               "unsigned", "bad_signature", "unknown_robot", "out_of_bounds", "stale_round",
               "protocol")
# What a rejection most likely means, for the one log line a node writes per kind: a host whose
# fleet key differs (or is missing) is refused by the ring, and should say why.
REJECTION_HINTS = {
    "bad_signature": "a peer signs with another fleet key: every host needs the same key file",
    "unsigned": "a peer runs without the fleet key: every host needs the same key file",
}
# 4 MiB: 5 robots x 9 patches x full cubic is about 0.2 MiB; the position-aware map
# (one block of P = 154) about 1.24 MB for 5 robots, with the wheel-history terms of its model of
# the instantaneous slip (P = 166, dense columns) about 1.7 MB: room for 10 robots
DEFAULT_MAX_BYTES = 4 << 20
MAX_INT = (1 << 53) - 1      # ids, rounds, counts stay exact in any JSON reader (IEEE double)

_REQUIRED = frozenset({"schema", "version", "kind", "round", "origin", "hop", "to", "sender",
                       "ring", "skipped", "estimates"})
_OPTIONAL = frozenset({"of", "meta", "hmac"})
_META_KEYS = frozenset({"features", "p"})
_ID_RE = re.compile(r"0|[1-9][0-9]{0,15}")  # canonical decimal, no sign, no leading zeros
_MAC_FIELD_RE = re.compile(r',"hmac":"([0-9a-f]{64})"')
_NUMBER_TYPES = frozenset({int, float})
_PATCH_REQUIRED = frozenset({"n", "F", "a"})
_PATCH_KEYS = _PATCH_REQUIRED | {"histogram", "input_range"}


class TokenError(ValueError):
    """A token was rejected. ``kind`` is one of ERROR_KINDS; ``message`` a one-line reason.

    ``token`` is set only for "stale_round": the message was authentic and well formed, and the
    protocol answers it (it refuses the round) instead of ignoring it.
    """

    def __init__(self, kind: str, message: str, token: Optional["Token"] = None) -> None:
        if kind not in ERROR_KINDS:
            raise ValueError(f"unknown TokenError kind {kind!r}")
        super().__init__(f"{kind}: {message}")
        self.kind = kind
        self.message = message
        self.token = token


@dataclass(frozen=True)
class PhysicalBounds:
    """Limits a decoded token must respect (see the module docstring for the inequalities)."""

    max_samples: int = 10_000_000     # n per patch per robot (about 28 h at 100 Hz)
    max_features: int = 256           # p per block (full cubic: 10; position-aware map: 154)
    max_patches: int = 4096           # patch ids 0 .. max_patches - 1
    max_robots: int = 256             # ring length and estimates per token
    max_bins: int = 1024              # residual-histogram bins per output
    max_weight: float = 1e10          # IRLS weight cap, seed Algorithm 1: 1 / |r + 1e-10|
    max_feature_abs: float = 1e4      # |feature| (unscaled cubic of wheel speeds up to ~21 rad/s)
    max_target_abs: float = 10.0      # |beta| (m/s) and |alpha| (rad)
    psd_rtol: float = 1e-6            # slack on Cauchy-Schwarz for rounding in X'WX

    def __post_init__(self) -> None:
        for name in ("max_samples", "max_features", "max_patches", "max_robots", "max_bins"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        for name in ("max_weight", "max_feature_abs", "max_target_abs", "psd_rtol"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")

    def entry_bounds(self, n: int) -> tuple[float, float]:
        """(bound on |F entries|, bound on |a entries|) for a patch of n samples."""
        w, x, y = self.max_weight, self.max_feature_abs, self.max_target_abs
        return n * w * x * x, n * w * x * y


DEFAULT_BOUNDS = PhysicalBounds()


@dataclass
class Token:
    """One message of the ring protocol (decoded); ``estimates``: robot id -> its information."""

    kind: str
    round: int
    origin: int
    hop: int
    sender: int
    to: int
    ring: tuple[int, ...] = ()
    skipped: tuple[int, ...] = ()
    estimates: dict[int, LocalInformation] = field(default_factory=dict)
    of: Optional[str] = None
    meta: Optional[dict[str, Any]] = None
    version: int = VERSION
    # Validated wire form of (some of) ``estimates``, reused by encode_token instead of
    # converting the arrays again: decode_token fills it, a forwarder passes it on.
    wire: Optional[dict[int, dict[str, Any]]] = field(default=None, repr=False, compare=False)


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def canonical_json(obj: Any) -> str:
    """Canonical text: sorted keys, no whitespace, ASCII, repr floats, NaN/Infinity refused."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False)


@lru_cache(maxsize=64)
def _triu(p: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(p)


def _mac(key: bytes, body: str) -> str:
    return _hmac.new(key, body.encode("utf-8"), hashlib.sha256).hexdigest()


def _check_key(key: Optional[bytes]) -> None:
    if key is not None and (not isinstance(key, (bytes, bytearray)) or len(key) == 0):
        # never echo the value
        raise ValueError("key must be non-empty bytes or None")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _int_field(v: Any, name: str, lo: int = 0, hi: int = MAX_INT) -> int:
    if isinstance(v, float) and not math.isfinite(v):   # "1e999" parses to inf
        raise TokenError("non_finite", f"{name} is not finite")
    if not _is_int(v):
        raise TokenError("schema", f"{name} must be an integer, got {type(v).__name__}")
    if v < lo or v > hi:
        raise TokenError("out_of_bounds", f"{name} = {v} outside [{lo}, {hi}]")
    return v


def _id_key(key: str, name: str) -> int:
    if not isinstance(key, str) or not _ID_RE.fullmatch(key):
        raise TokenError("schema", f"{name} key must be a canonical decimal integer string")
    return int(key)


def _robot(v: Any, name: str, known: Optional[frozenset[int]]) -> int:
    rid = _int_field(v, name)
    if known is not None and rid not in known:
        raise TokenError("unknown_robot", f"{name} {rid} is not a ring member")
    return rid


def _robot_list(v: Any, name: str, known: Optional[frozenset[int]],
                bounds: PhysicalBounds) -> tuple[int, ...]:
    if not isinstance(v, list):
        raise TokenError("schema", f"{name} must be a list")
    if len(v) > bounds.max_robots:
        raise TokenError("out_of_bounds", f"{name} has {len(v)} > {bounds.max_robots} entries")
    ids = tuple(_robot(x, name, known) for x in v)
    if len(set(ids)) != len(ids):
        raise TokenError("duplicate", f"{name} lists a robot twice")
    return ids


def _check_rows(v: Any, rows: int, cols: Optional[int], name: str) -> int:
    """``rows`` equal-length lists of JSON numbers (int or float, not bool); returns the length."""
    if not isinstance(v, list) or len(v) != rows:
        raise TokenError("schema", f"{name} must be a list of {rows} lists")
    for row in v:
        if not isinstance(row, list) or (cols is not None and len(row) != cols):
            raise TokenError("schema", f"{name} rows must be lists of {cols} numbers")
        if not set(map(type, row)) <= _NUMBER_TYPES:   # exact types: bool is not a number here
            raise TokenError("schema", f"{name} entries must be numbers")
    if len({len(row) for row in v}) != 1:
        raise TokenError("schema", f"{name} rows differ in length")
    return len(v[0])


def _to_array(lists: list, names: list[str], what: str) -> np.ndarray:
    try:
        arr = np.array(lists, dtype=float)
    except OverflowError:
        raise TokenError("out_of_bounds", f"{names[0]}..: {what} has an integer too large for a "
                                          "double") from None
    finite = np.isfinite(arr).reshape(len(lists), -1).all(axis=1)
    if not finite.all():
        raise TokenError("non_finite", f"{names[int(np.argmin(finite))]}: non-finite {what}")
    return arr


def _check_patches(F: np.ndarray, a: np.ndarray, n: np.ndarray, bounds: PhysicalBounds,
                   names: list[str]) -> None:
    """Physical bounds (module docstring), vectorised over k patches of one p:
    F (k, 3, p, p) full symmetric blocks, a (k, 3, p), n (k,) sample counts."""
    n = np.asarray(n, dtype=float)
    f_max, a_max = bounds.entry_bounds(n)
    abs_f = np.abs(F)
    diag = np.diagonal(F, axis1=2, axis2=3)                       # (k, 3, p)
    root = np.sqrt(np.maximum(diag, 0.0))
    cs = root[..., :, None] * root[..., None, :] * (1.0 + bounds.psd_rtol)
    checks = (
        ((n < 0) | (n > bounds.max_samples), f"n outside [0, {bounds.max_samples}]"),
        ((diag < 0.0).any(axis=(1, 2)), "negative diagonal in F"),
        ((abs_f > f_max[:, None, None, None]).any(axis=(1, 2, 3)),
         "|F| exceeds n * w_max * x_max^2"),
        ((np.abs(a) > a_max[:, None, None]).any(axis=(1, 2)),
         "|a| exceeds n * w_max * x_max * y_max"),
        ((abs_f > cs).any(axis=(1, 2, 3)), "F violates |F_jk| <= sqrt(F_jj F_kk)"),
    )
    for bad, why in checks:
        if bad.any():
            raise TokenError("out_of_bounds", f"{names[int(np.argmax(bad))]}: {why}")


def _histogram_to_wire(hist: np.ndarray, n: int, where: str) -> list:
    h = np.asarray(hist)
    if h.ndim != 2 or h.shape[0] != NUM_OUTPUTS or h.shape[1] < 1:
        raise TokenError("schema", f"{where}: histogram must be (3, bins)")
    return [[int(c) for c in row] for row in h]


def _range_to_wire(rng: np.ndarray, where: str) -> list:
    r = np.asarray(rng, dtype=float)
    if r.shape != (2, 2):
        raise TokenError("schema", f"{where}: input_range must be (2, 2)")
    if not np.all(np.isfinite(r)):
        raise TokenError("non_finite", f"{where}: input_range is not finite")
    return r.tolist()


def _optional_from_wire(patch: dict, n: int, bounds: PhysicalBounds, where: str
                        ) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]:
    """Validate a patch's optional fields; returns (histogram int64 (3, bins), range (2, 2)).

    histogram: counts of |residual| per output (slip_estimator.fleet_irls), each count and each
    output's total in [0, n] (a histogram counts at most the patch's n samples), bins <= max_bins.
    input_range: [[wl_min, wl_max], [wr_min, wr_max]] rad/s, min <= max, |w| <= max_feature_abs
    (the seed's features contain the raw wheel speeds).
    """
    hist = rng = None
    if "histogram" in patch:
        h = patch["histogram"]
        if not isinstance(h, list) or len(h) != NUM_OUTPUTS or not all(
                isinstance(row, list) and row and set(map(type, row)) <= {int} for row in h) \
                or len({len(row) for row in h}) != 1:
            raise TokenError("schema", f"{where}: histogram must be 3 equal lists of integers")
        if len(h[0]) > bounds.max_bins:
            raise TokenError("out_of_bounds", f"{where}: more than {bounds.max_bins} bins")
        if any(c < 0 or c > n for row in h for c in row) or any(sum(row) > n for row in h):
            raise TokenError("out_of_bounds", f"{where}: histogram counts outside [0, n = {n}]")
        hist = np.array(h, dtype=np.int64)
    if "input_range" in patch:
        r = patch["input_range"]
        if _check_rows(r, 2, 2, f"{where} input_range") != 2:
            raise TokenError("schema", f"{where}: input_range must be 2 x 2")
        rng = _to_array([r], [where], "input_range")[0]
        if np.any(rng[:, 0] > rng[:, 1]) or np.any(np.abs(rng) > bounds.max_feature_abs):
            raise TokenError("out_of_bounds", f"{where}: input_range needs min <= max, "
                                              f"|w| <= {bounds.max_feature_abs:g}")
    return hist, rng


# --------------------------------------------------------------------------------------------
# LocalInformation <-> wire
# --------------------------------------------------------------------------------------------
def local_information_to_wire(info: LocalInformation, bounds: Optional[PhysicalBounds] = None,
                              symmetry_rtol: float = 1e-9) -> dict[str, Any]:
    """Wire form {"fit_index", "patches"} of one robot's information (upper triangles only).

    F blocks must be symmetric to ``symmetry_rtol`` relative to the block's largest entry
    (X'WX computed in floating point can differ in the last bit between F_jk and F_kj); the
    upper triangle is what is sent. With ``bounds`` the physical-bound checks of the decoder
    run here too, so a robot never sends what its peers would refuse.
    Raises TokenError (a ValueError) on bad input.
    """
    if not isinstance(info, LocalInformation):
        raise TokenError("schema", "expected a LocalInformation")
    fit_index = _int_field(info.fit_index, "fit_index")
    patches: dict[str, Any] = {}
    for pid, patch in info.patches.items():
        pid = _int_field(int(pid) if isinstance(pid, np.integer) else pid, "patch id")
        F, a = np.asarray(patch.F, dtype=float), np.asarray(patch.a, dtype=float)
        if F.ndim != 3 or F.shape[0] != NUM_OUTPUTS or F.shape[1] != F.shape[2] \
                or a.shape != F.shape[:2] or F.shape[1] < 1:
            raise TokenError("schema", f"patch {pid}: F must be (3, p, p) and a (3, p)")
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(a))):
            raise TokenError("non_finite", f"patch {pid}: non-finite entry in F or a")
        scale = np.max(np.abs(F), axis=(1, 2), keepdims=True)
        if np.any(np.abs(F - np.swapaxes(F, 1, 2)) > symmetry_rtol * scale):
            raise TokenError("schema", f"patch {pid}: F blocks are not symmetric")
        n = _int_field(int(patch.num_samples), "num_samples")
        p = F.shape[1]
        iu, ju = _triu(p)
        upper = F[:, iu, ju]
        if bounds is not None:
            if p > bounds.max_features or pid >= bounds.max_patches:
                raise TokenError("out_of_bounds", f"patch {pid}: p or patch id over the caps")
            full = np.zeros_like(F)
            full[:, iu, ju] = upper
            full[:, ju, iu] = upper
            _check_patches(full[None], a[None], np.array([n]), bounds, [f"patch {pid}"])
        entry = {"n": n, "F": upper.tolist(), "a": a.tolist()}
        if patch.histogram is not None:
            entry["histogram"] = _histogram_to_wire(patch.histogram, n, f"patch {pid}")
        if patch.input_range is not None:
            entry["input_range"] = _range_to_wire(patch.input_range, f"patch {pid}")
        if bounds is not None:
            _optional_from_wire(entry, n, bounds, f"patch {pid}")
        patches[str(pid)] = entry
    return {"fit_index": fit_index, "patches": patches}


def wire_to_local_information(robot: int, wire: Any, bounds: PhysicalBounds = DEFAULT_BOUNDS,
                              num_features: Optional[int] = None) -> LocalInformation:
    """Validate one robot's wire estimate and rebuild it (F mirrored from its upper triangle)."""
    where = f"robot {robot}"
    if not isinstance(wire, dict) or set(wire) != {"fit_index", "patches"}:
        raise TokenError("schema", f"{where}: estimate must have exactly fit_index and patches")
    fit_index = _int_field(wire["fit_index"], f"{where} fit_index")
    raw = wire["patches"]
    if not isinstance(raw, dict):
        raise TokenError("schema", f"{where}: patches must be an object")
    if len(raw) > bounds.max_patches:
        raise TokenError("out_of_bounds", f"{where}: {len(raw)} patches > {bounds.max_patches}")
    groups: dict[int, list[tuple]] = {}   # p -> [(pid, name, n, F rows, a rows, extras)]
    for key, patch in raw.items():
        pid = _id_key(key, "patch")
        pw = f"{where} patch {pid}"
        if pid >= bounds.max_patches:
            raise TokenError("out_of_bounds", f"{pw}: id >= {bounds.max_patches}")
        if not isinstance(patch, dict) or not _PATCH_REQUIRED <= set(patch) <= _PATCH_KEYS:
            raise TokenError("schema", f"{pw}: must have n, F, a (+ histogram, input_range)")
        n = _int_field(patch["n"], f"{pw} n", 0, bounds.max_samples)
        p = _check_rows(patch["a"], NUM_OUTPUTS, None, f"{pw} a")
        if p < 1 or p > bounds.max_features:
            raise TokenError("out_of_bounds", f"{pw}: p = {p} outside [1, {bounds.max_features}]")
        if num_features is not None and p != num_features:
            raise TokenError("schema", f"{pw}: p = {p} but meta says {num_features}")
        _check_rows(patch["F"], NUM_OUTPUTS, p * (p + 1) // 2, f"{pw} F")
        extra = _optional_from_wire(patch, n, bounds, pw)
        groups.setdefault(p, []).append((pid, pw, n, patch["F"], patch["a"], extra))
    patches: dict[int, PatchInformation] = {}
    for p, group in groups.items():   # one vectorised conversion and check per feature count
        names = [g[1] for g in group]
        upper = _to_array([g[3] for g in group], names, "F")          # (k, 3, p(p+1)/2)
        a = _to_array([g[4] for g in group], names, "a")              # (k, 3, p)
        iu, ju = _triu(p)
        F = np.zeros((len(group), NUM_OUTPUTS, p, p))
        F[:, :, iu, ju] = upper
        F[:, :, ju, iu] = upper
        ns = np.array([g[2] for g in group])
        _check_patches(F, a, ns, bounds, names)
        for i, (pid, _, n, _, _, (hist, rng)) in enumerate(group):
            patches[pid] = PatchInformation(F[i], a[i], n, hist, rng)
    patches = {pid: patches[pid] for pid in sorted(patches)}
    return LocalInformation(robot, fit_index, patches)


# --------------------------------------------------------------------------------------------
# token <-> text
# --------------------------------------------------------------------------------------------
def token_to_wire(token: Token, bounds: Optional[PhysicalBounds] = None) -> dict[str, Any]:
    """The JSON object of a token, without "hmac"."""
    if token.kind not in KINDS:
        raise TokenError("schema", f"kind must be one of {KINDS}")
    cache = token.wire or {}
    estimates = {}
    for rid, info in token.estimates.items():
        wire = cache.get(rid)
        estimates[str(_int_field(rid, "robot"))] = (
            wire if wire is not None else local_information_to_wire(info, bounds))
    obj: dict[str, Any] = {
        "schema": SCHEMA, "version": VERSION, "kind": token.kind,
        "round": _int_field(token.round, "round"), "origin": _int_field(token.origin, "origin"),
        "hop": _int_field(token.hop, "hop"), "to": _int_field(token.to, "to"),
        "sender": _int_field(token.sender, "sender"),
        "ring": [_int_field(r, "ring") for r in token.ring],
        "skipped": [_int_field(r, "skipped") for r in token.skipped],
        "estimates": estimates,
    }
    if token.of is not None:
        obj["of"] = token.of
    if token.meta is not None:
        obj["meta"] = dict(token.meta)
    return obj


def encode_token(token: Token, key: Optional[bytes] = None, max_bytes: Optional[int] = None,
                 bounds: Optional[PhysicalBounds] = None) -> str:
    """Canonical JSON of ``token``; with ``key`` an "hmac" field (HMAC-SHA256 of the rest).

    Raises TokenError("too_large") when the text would exceed ``max_bytes``.
    """
    _check_key(key)
    obj = token_to_wire(token, bounds)
    # "estimates" sorts first and "hmac" second among the top-level keys, so the canonical text
    # is '{"estimates":E,' + the canonical rest without its "{": each part is serialised once.
    head = '{"estimates":' + canonical_json(obj.pop("estimates")) + ","
    rest = canonical_json(obj)[1:]
    text = head + rest
    if key is not None:
        text = head + f'"hmac":"{_mac(bytes(key), text)}",' + rest
    if max_bytes is not None and len(text) > max_bytes:
        raise TokenError("too_large", f"encoded token is {len(text)} > {max_bytes} bytes")
    return text


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise TokenError("duplicate", "duplicate key in a JSON object")
        out[k] = v
    return out


def _refuse_constant(name: str) -> Any:
    raise TokenError("non_finite", f"{name} is not allowed")


def _parse(text: str) -> Any:
    """Strict JSON: duplicate keys and NaN/Infinity literals refused (overflow to inf is caught
    where numbers are read: ``_int_field`` and ``_number_rows``)."""
    try:
        obj = json.loads(text, object_pairs_hook=_no_duplicate_keys,
                         parse_constant=_refuse_constant)
    except TokenError:
        raise
    except (ValueError, RecursionError) as exc:  # JSONDecodeError is a ValueError
        raise TokenError("bad_json", type(exc).__name__) from None
    return obj


def _check_header(obj: Any) -> None:
    if not isinstance(obj, dict):
        raise TokenError("schema", "top level must be a JSON object")
    if obj.get("schema") != SCHEMA:
        raise TokenError("schema", f"schema must be {SCHEMA!r}")
    version = obj.get("version")
    if not _is_int(version) or version != VERSION:
        raise TokenError("version", f"unsupported version (this reader speaks {VERSION})")


def decode_token(text: Union[str, bytes, bytearray], key: Optional[bytes] = None,
                 known_robots: Optional[Iterable[int]] = None,
                 max_bytes: int = DEFAULT_MAX_BYTES, bounds: PhysicalBounds = DEFAULT_BOUNDS,
                 min_round: Optional[Mapping[int, int]] = None) -> Token:
    """Parse and validate one token; raise TokenError(kind, message) on anything wrong.

    key: when given, the "hmac" field must be present ("unsigned") and match ("bad_signature").
    known_robots: ids allowed anywhere in the token ("unknown_robot" otherwise).
    min_round: origin -> lowest acceptable round for "collect"/"distribute" ("stale_round").
    """
    _check_key(key)
    if isinstance(text, (bytes, bytearray)):
        if len(text) > max_bytes:
            raise TokenError("too_large", f"{len(text)} > {max_bytes} bytes")
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError:
            raise TokenError("bad_json", "not UTF-8") from None
    elif isinstance(text, str):
        if len(text) > max_bytes:  # a character is at least one byte
            raise TokenError("too_large", f"more than {max_bytes} bytes")
        try:
            size = len(text.encode("utf-8"))
        except UnicodeEncodeError:
            raise TokenError("bad_json", "not encodable as UTF-8") from None
        if size > max_bytes:
            raise TokenError("too_large", f"{size} > {max_bytes} bytes")
    else:
        raise TokenError("bad_json", f"expected str or bytes, got {type(text).__name__}")

    obj = None
    if key is not None:
        # Authenticate the received bytes, then parse exactly those bytes: the canonical text
        # minus its ',"hmac":"<hex>"' member is the body the sender signed.
        if text.count('"hmac"') == 1:
            found = _MAC_FIELD_RE.search(text)
            if found is not None:
                body = text[:found.start()] + text[found.end():]
                if _hmac.compare_digest(found.group(1), _mac(bytes(key), body)):
                    obj = _parse(body)
                    if not isinstance(obj, dict):
                        raise TokenError("schema", "top level must be a JSON object")
        if obj is None:   # not authentic: parse only to say precisely what is wrong
            bad = _parse(text)
            _check_header(bad)
            if not isinstance(bad, dict) or "hmac" not in bad:
                raise TokenError("unsigned", "hmac missing and a key is configured")
            raise TokenError("bad_signature", "hmac does not match")
        _check_header(obj)
    else:
        obj = _parse(text)
        _check_header(obj)
        mac = obj.pop("hmac", None)
        if mac is not None and not isinstance(mac, str):
            raise TokenError("schema", "hmac must be a string")

    keys = set(obj)
    if not _REQUIRED <= keys or not keys <= (_REQUIRED | _OPTIONAL):
        missing, extra = sorted(_REQUIRED - keys), sorted(keys - _REQUIRED - _OPTIONAL)
        raise TokenError("schema", f"fields: missing {missing}, unexpected {extra}")
    kind = obj["kind"]
    if kind not in KINDS:
        raise TokenError("schema", f"kind must be one of {KINDS}")
    known = None if known_robots is None else frozenset(known_robots)
    rnd = _int_field(obj["round"], "round")
    hop = _int_field(obj["hop"], "hop")
    origin = _robot(obj["origin"], "origin", known)
    sender = _robot(obj["sender"], "sender", known)
    to = _robot(obj["to"], "to", known)
    ring = _robot_list(obj["ring"], "ring", known, bounds)
    skipped = _robot_list(obj["skipped"], "skipped", known, bounds)
    if set(ring) & set(skipped):
        raise TokenError("duplicate", "a robot is both in ring and skipped")

    of = obj.get("of")
    if kind in ("ack", "nack"):
        if of not in DATA_KINDS:
            raise TokenError("schema", f"{kind} needs of in {DATA_KINDS}")
    elif of is not None:
        raise TokenError("schema", f"{kind} must not have of")

    meta = obj.get("meta")
    p_meta = None
    if meta is not None:
        if not isinstance(meta, dict) or not set(meta) <= _META_KEYS:
            raise TokenError("schema", f"meta may only hold {sorted(_META_KEYS)}")
        if "features" in meta and (not isinstance(meta["features"], str)
                                   or len(meta["features"]) > 64):
            raise TokenError("schema", "meta.features must be a string of <= 64 characters")
        if "p" in meta:
            p_meta = _int_field(meta["p"], "meta.p", 1, bounds.max_features)

    raw = obj["estimates"]
    if not isinstance(raw, dict):
        raise TokenError("schema", "estimates must be an object")
    if kind in ("ack", "hello") and (raw or ring or skipped):
        raise TokenError("schema", f"{kind} carries no ring, skipped or estimates")
    if kind in DATA_KINDS and not ring:
        raise TokenError("schema", f"{kind} needs a non-empty ring")
    if kind == "nack" and not ring and raw:
        raise TokenError("schema", "a refusing nack (empty ring) carries no estimates")
    if len(raw) > bounds.max_robots:
        raise TokenError("out_of_bounds", f"{len(raw)} estimates > {bounds.max_robots}")
    estimates: dict[int, LocalInformation] = {}
    for k, v in raw.items():
        rid = _id_key(k, "estimates")
        if rid > MAX_INT:
            raise TokenError("out_of_bounds", "robot id too large")
        if known is not None and rid not in known:
            raise TokenError("unknown_robot", f"estimate of robot {rid}, not a ring member")
        estimates[rid] = wire_to_local_information(rid, v, bounds, p_meta)

    token = Token(kind, rnd, origin, hop, sender, to, ring, skipped, estimates, of,
                  None if meta is None else dict(meta), VERSION,
                  wire={int(k): v for k, v in raw.items()})
    if min_round is not None and kind in DATA_KINDS:
        floor = min_round.get(origin)
        if floor is not None and rnd < floor:
            raise TokenError("stale_round", f"round {rnd} of robot {origin} < {floor}", token)
    return token
