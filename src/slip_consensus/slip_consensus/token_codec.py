"""Wire format of the ring token (seed section II-A "Communication System", section III-C).

The seed passes "a JSON message containing its local estimation, identified by the robot's
unique ID" around the ring, and every robot ends up with every estimate: a token of n robots is
O(n) long and a round costs O(n^2) bytes. Here the first pass carries the running SUM of the
robots' information (plus the list of who is in it), and the second pass the solved global model,
so a token's size does not depend on the number of robots: schema ``"slip-token"``, version 3.

Top-level object (canonical JSON: sorted keys, no spaces, ASCII)::

    schema    "slip-token"
    version   3
    kind      "collect" (first pass) | "distribute" (second pass) | "ack" | "nack" | "hello"
    round     int >= 0, increasing per originator
    origin    robot id that started the round (the round leader)
    hop       int >= 0, forwards so far (the leader's first send is hop 1)
    to        recipient robot id (signed, so a captured message cannot be replayed to another robot)
    sender    robot id of the robot that sent this copy
    ring      [robot ids], the robots still in the round, in ring order, leader first
    skipped   [robot ids] dropped from the ring during the first pass (did not answer)
    sum       (collect) null, or the running sum of the round:
              {"key": int (the contributions' fit_index), "contributors": [robot ids],
               "patches": {"<patch id>": {"p": int, "n": int, "F": A, "a": A,
                                          "bins": int, "histogram": A, "input_range": [[2], [2]]}}}
              (bins/histogram and input_range optional: the residual counts per output and the
              wheel-speed range of slip_estimator.fleet_irls, summed and united like F and a)
    result    (distribute) the global model the round's sum solves to:
              {"key": int, "contributors": [robot ids], "converged": bool (the update's rounds
               end with this one: slip_estimator.fleet_irls.round_converged),
               "patches": {"<patch id>": {"p": int, "n": int, "theta": A, "scale": A,
                                          "input_range": [[2], [2]], "q": int, "instantaneous": A}}}
              (theta absent: the sum did not determine the patch; scale absent: no histogram yet;
              q/instantaneous: the model of the instantaneous slip, slip_estimator.instantaneous)
    of        (ack / nack only) the kind being answered: "collect" | "distribute"
    meta      (optional) {"features": feature-set name, "p": features per block}
    hmac      (when a key is configured) HMAC-SHA256 hex of the canonical JSON of all other fields

A is a packed array of doubles: "<mask>.<values>", both standard base64; mask: one bit per entry
(numpy.packbits order, pad bits zero), set where the entry is not zero; values: the non-zero
entries as little-endian IEEE 754 doubles, in order. So the numbers travel bit-exactly in about
10.7 characters each (decimal text takes 18-24), and a sparse block (the position-aware map's)
pays only for its non-zeros. F carries, per output block (beta_l, beta_r, alpha), the independent
entries of the symmetric p x p block: the upper triangle, row-major (``numpy.triu_indices``
order); the decoder mirrors it. Counts (histograms) travel the same way and must be integers.

Control kinds: "ack" acknowledges one hop; "nack" (empty ring) refuses a stale round; "hello"
announces a robot (hop 0) or answers one (hop 1), ``round`` carrying the last round id the sender
knows from the robot it talks to.

Validation (``decode_token``) is strict and fails with ``TokenError(kind, message)``, kind one of
``ERROR_KINDS``. The order is: size (before parsing), JSON syntax, duplicate object keys,
NaN/Infinity literals and float overflow, schema name, version, signature, field layout,
robot ids, physical bounds, stale round. Physical bounds (``PhysicalBounds``), which hold
for any weighted normal equations F = X'WX, a = X'Wy with 0 <= w <= max_weight,
|x| <= max_feature_abs, |y| <= max_target_abs over n samples, and so for any sum of them:

    0 <= n <= max_samples * contributors
    F_jj >= 0                                    (diagonal of X'WX)
    |F_jk| <= n * max_weight * max_feature_abs^2
    |a_j|  <= n * max_weight * max_feature_abs * max_target_abs
    |F_jk| <= sqrt(F_jj F_kk) (1 + psd_rtol)      (Cauchy-Schwarz: 2 x 2 minors of a PSD block)

so n = 0 forces an all-zero patch. Histogram counts and each output's total lie in [0, n];
an input range has min <= max and |w| <= max_feature_abs; a result's theta and instantaneous
entries are finite with |entry| <= max_coefficient_abs, its scales in (0, max_target_abs].
The defaults are loose on purpose (seed IRLS weights reach 1 / 1e-10, unscaled cubic features
of wheel speeds reach 11^3): they catch garbage and unit errors, not a bad fit. A robot cannot
check a peer's share of a sum; it checks the sum (the bounds hold for sums), that the sum grows
only by contributors it has not seen (a robot listed twice is refused), and the signature.

Signing: the MAC is computed over the canonical text; a receiver with a key removes the
',"hmac":"<hex>"' member from the received text, checks the MAC over the rest and parses only
those authenticated bytes (no re-encoding). The HMAC key never appears in an exception or a repr.
"""
from __future__ import annotations

import base64
import binascii
import hashlib
import hmac as _hmac
import json
import math
import re
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any, Iterable, Mapping, Optional, Union

import numpy as np

from slip_estimator.information import NUM_OUTPUTS, LocalInformation, PatchInformation

SCHEMA = "slip-token"
VERSION = 3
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
# 4 MiB: a token holds one sum (or one model) whatever the fleet's size; the position-aware map's
# sum (one block of P = 154, 3 outputs) is about 0.1 MB packed, with the wheel-history terms of
# its model of the instantaneous slip (P = 166, dense columns) about 0.3 MB
DEFAULT_MAX_BYTES = 4 << 20
MAX_INT = (1 << 53) - 1      # ids, rounds, counts stay exact in any JSON reader (IEEE double)

_REQUIRED = frozenset({"schema", "version", "kind", "round", "origin", "hop", "to", "sender",
                       "ring", "skipped"})
_OPTIONAL = frozenset({"sum", "result", "of", "meta", "hmac"})
_META_KEYS = frozenset({"features", "p"})
_ID_RE = re.compile(r"0|[1-9][0-9]{0,15}")  # canonical decimal, no sign, no leading zeros
# the "hmac" member of a signed text (first among a token's keys, but any place is read)
_MAC_FIELD_RE = re.compile(r'\{"hmac":"([0-9a-f]{64})",|,"hmac":"([0-9a-f]{64})"(?=[,}])')
_NUMBER_TYPES = frozenset({int, float})
_SUM_KEYS = frozenset({"key", "contributors", "patches"})
_RESULT_KEYS = _SUM_KEYS | {"converged"}
_SUM_PATCH_REQUIRED = frozenset({"p", "n", "F", "a"})
_SUM_PATCH_KEYS = _SUM_PATCH_REQUIRED | {"bins", "histogram", "input_range"}
_RESULT_PATCH_KEYS = frozenset({"n", "p", "theta", "scale", "input_range", "q", "instantaneous"})
_B64_RE = re.compile(r"[A-Za-z0-9+/]*={0,2}")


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
    max_coefficient_abs: float = 1e12  # |theta| of a result (the solve caps the condition number)

    def __post_init__(self) -> None:
        for name in ("max_samples", "max_features", "max_patches", "max_robots", "max_bins"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        for name in ("max_weight", "max_feature_abs", "max_target_abs", "psd_rtol",
                     "max_coefficient_abs"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")

    def entry_bounds(self, n: int) -> tuple[float, float]:
        """(bound on |F entries|, bound on |a entries|) for a patch of n samples."""
        w, x, y = self.max_weight, self.max_feature_abs, self.max_target_abs
        return n * w * x * x, n * w * x * y


DEFAULT_BOUNDS = PhysicalBounds()


@dataclass
class RoundSums:
    """The running sum of a round: the information of ``contributors`` (in the order they were
    added), all of one ``key`` (their fit_index: which update and IRLS round)."""

    key: int
    contributors: tuple[int, ...]
    patches: dict[int, PatchInformation]

    def plus(self, info: LocalInformation) -> "RoundSums":
        """A new sum with ``info`` added after the others (so every robot's floats agree).

        Raises ValueError when ``info`` is of another key, its robot is already in, or a patch
        does not add (another feature count, histogram on one side only)."""
        if info.fit_index != self.key:
            raise ValueError(f"estimate of key {info.fit_index} added to a sum of key {self.key}")
        if info.robot in self.contributors:
            raise ValueError(f"robot {info.robot} is already in the sum")
        patches = dict(self.patches)
        for pid, patch in info.patches.items():
            have = patches.get(pid)
            if have is not None and have.num_features != patch.num_features:
                raise ValueError(f"patch {pid}: {patch.num_features} features, the sum has {have.num_features}")
            patches[pid] = patch if have is None else have + patch
        return RoundSums(self.key, self.contributors + (info.robot,),
                         {pid: patches[pid] for pid in sorted(patches)})

    @classmethod
    def of(cls, info: LocalInformation) -> "RoundSums":
        return cls(int(info.fit_index), (int(info.robot),),
                   {pid: info.patches[pid] for pid in sorted(info.patches)})


@dataclass
class PatchSolution:
    """One patch of a round's global model: theta (3, p) or None (not determined by the sum),
    the residual scale (3,) for the next round's weights or None, the sample count and wheel-speed
    range of the sum, and the model of the instantaneous slip (3, q) or None."""

    num_samples: int
    theta: Optional[np.ndarray] = None
    scale: Optional[np.ndarray] = None
    input_range: Optional[np.ndarray] = None
    instantaneous: Optional[np.ndarray] = None


@dataclass
class RoundSolution:
    """The global model one round's sum solves to (what the second pass carries)."""

    key: int
    contributors: tuple[int, ...]
    patches: dict[int, PatchSolution]
    converged: bool = False       # the update's rounds end with this one (fleet_irls.round_converged)


@dataclass
class Token:
    """One message of the ring protocol (decoded). ``sums``: a collect's running sum (None: nobody
    has added yet); ``result``: a distribute's global model."""

    kind: str
    round: int
    origin: int
    hop: int
    sender: int
    to: int
    ring: tuple[int, ...] = ()
    skipped: tuple[int, ...] = ()
    sums: Optional[RoundSums] = None
    result: Optional[RoundSolution] = None
    of: Optional[str] = None
    meta: Optional[dict[str, Any]] = None
    version: int = VERSION
    # Validated wire form of ``sums`` or ``result``, reused by encode_token instead of packing the
    # arrays again: decode_token fills it, a forwarder passes it on.
    wire: Optional[dict[str, Any]] = field(default=None, repr=False, compare=False)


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


# --------------------------------------------------------------------------------------------
# packed arrays: "<mask>.<values>" (module docstring)
# --------------------------------------------------------------------------------------------
def pack_array(values: Any) -> str:
    """Packed form of an array of doubles (flattened in C order): bit-exact, zeros cost one bit.

    -0.0 travels as 0.0 (the mask marks zeros by value)."""
    v = np.ascontiguousarray(values, dtype="<f8").ravel()
    nonzero = v != 0.0
    mask = base64.b64encode(np.packbits(nonzero).tobytes()).decode("ascii")
    return mask + "." + base64.b64encode(v[nonzero].tobytes()).decode("ascii")


def _b64(text: str, where: str) -> bytes:
    if not _B64_RE.fullmatch(text) or len(text) % 4:
        raise TokenError("schema", f"{where}: not standard base64")
    try:
        # the alphabet and the padding are checked above (what b64decode(validate=True) checks)
        return binascii.a2b_base64(text)
    except (binascii.Error, ValueError):
        raise TokenError("schema", f"{where}: not standard base64") from None


def unpack_array(text: Any, size: int, where: str, integers: bool = False) -> np.ndarray:
    """The ``size`` doubles of a packed array; TokenError unless it is exactly that (canonical:
    pad bits zero, no zero among the values, every value finite; ``integers``: whole numbers)."""
    if not isinstance(text, str) or text.count(".") != 1:
        raise TokenError("schema", f"{where}: a packed array is a string '<mask>.<values>'")
    mask_text, values_text = text.split(".")
    mask = _b64(mask_text, where)
    if len(mask) != (size + 7) // 8:
        raise TokenError("schema", f"{where}: mask of {len(mask)} bytes for {size} entries")
    bits = int.from_bytes(mask, "big")
    if size % 8 and bits & ((1 << (8 - size % 8)) - 1):    # numpy.packbits: first entry = top bit
        raise TokenError("schema", f"{where}: mask pad bits set")
    count = bits.bit_count()
    raw = _b64(values_text, where)
    if len(raw) != 8 * count:
        raise TokenError("schema", f"{where}: {len(raw)} value bytes for {count} non-zeros")
    values = np.frombuffer(raw, dtype="<f8")
    if not np.isfinite(values).all():
        raise TokenError("non_finite", f"{where}: non-finite value")
    if not values.all():
        raise TokenError("schema", f"{where}: a zero among the non-zero values")
    if integers and (values != np.rint(values)).any():
        raise TokenError("schema", f"{where}: counts must be whole numbers")
    if count == size:                                        # no zeros: the values are the array
        return values.astype(float)
    out = np.zeros(size)
    out[np.unpackbits(np.frombuffer(mask, dtype=np.uint8), count=size).view(bool)] = values
    return out


def _range_to_wire(rng: np.ndarray, where: str) -> list:
    r = np.asarray(rng, dtype=float)
    if r.shape != (2, 2):
        raise TokenError("schema", f"{where}: input_range must be (2, 2)")
    if not np.all(np.isfinite(r)):
        raise TokenError("non_finite", f"{where}: input_range is not finite")
    return r.tolist()


def _range_from_wire(r: Any, bounds: PhysicalBounds, where: str) -> np.ndarray:
    """[[wl_min, wl_max], [wr_min, wr_max]] rad/s, min <= max, |w| <= max_feature_abs (the
    seed's features contain the raw wheel speeds)."""
    if _check_rows(r, 2, 2, f"{where} input_range") != 2:
        raise TokenError("schema", f"{where}: input_range must be 2 x 2")
    try:
        (lo_l, hi_l), (lo_r, hi_r) = values = [[float(v) for v in row] for row in r]
    except OverflowError:
        raise TokenError("out_of_bounds", f"{where}..: input_range has an integer too large for a "
                                          "double") from None
    if not all(math.isfinite(v) for v in (lo_l, hi_l, lo_r, hi_r)):
        raise TokenError("non_finite", f"{where}: non-finite input_range")
    limit = bounds.max_feature_abs
    if lo_l > hi_l or lo_r > hi_r or max(abs(lo_l), abs(hi_l), abs(lo_r), abs(hi_r)) > limit:
        raise TokenError("out_of_bounds", f"{where}: input_range needs min <= max, "
                                          f"|w| <= {bounds.max_feature_abs:g}")
    return np.array(values)


def _check_histogram(hist: np.ndarray, n: int, where: str) -> None:
    if hist.min() < 0 or hist.max() > n or hist.sum(axis=1).max() > n:
        raise TokenError("out_of_bounds", f"{where}: histogram counts outside [0, n = {n}]")


def _key_and_contributors(wire: Any, keys: frozenset, known: Optional[frozenset[int]],
                          bounds: PhysicalBounds, where: str) -> tuple[int, tuple[int, ...], dict]:
    if not isinstance(wire, dict) or set(wire) != keys:
        raise TokenError("schema", f"{where} must have exactly {sorted(keys)}")
    key = _int_field(wire["key"], f"{where} key")
    contributors = _robot_list(wire["contributors"], f"{where} contributors", known, bounds)
    if not contributors:
        raise TokenError("schema", f"{where}: no contributors")
    patches = wire["patches"]
    if not isinstance(patches, dict):
        raise TokenError("schema", f"{where}: patches must be an object")
    if len(patches) > bounds.max_patches:
        raise TokenError("out_of_bounds", f"{where}: {len(patches)} patches > {bounds.max_patches}")
    return key, contributors, patches


def _patch_header(key: str, patch: Any, required: frozenset, allowed: frozenset, max_n: int,
                  bounds: PhysicalBounds, where: str) -> tuple[int, str, Optional[int], int]:
    pid = _id_key(key, "patch")
    pw = f"{where} patch {pid}"
    if pid >= bounds.max_patches:
        raise TokenError("out_of_bounds", f"{pw}: id >= {bounds.max_patches}")
    if not isinstance(patch, dict) or not required <= set(patch) <= allowed:
        raise TokenError("schema", f"{pw}: fields must be {sorted(required)} (+ {sorted(allowed - required)})")
    p = _int_field(patch["p"], f"{pw} p", 1, bounds.max_features) if "p" in patch else None
    n = _int_field(patch["n"], f"{pw} n", 0, max_n)
    return pid, pw, p, n


# --------------------------------------------------------------------------------------------
# the first pass's sum <-> wire
# --------------------------------------------------------------------------------------------
def sums_to_wire(sums: RoundSums, bounds: Optional[PhysicalBounds] = None,
                 symmetry_rtol: float = 1e-9) -> dict[str, Any]:
    """Wire form of a running sum (upper triangles only, packed).

    F blocks must be symmetric to ``symmetry_rtol`` relative to the block's largest entry
    (X'WX computed in floating point can differ in the last bit between F_jk and F_kj); the
    upper triangle is what is sent. With ``bounds`` the physical-bound checks of the decoder
    run here too, so a robot never sends what its peers would refuse.
    Raises TokenError (a ValueError) on bad input.
    """
    if not isinstance(sums, RoundSums):
        raise TokenError("schema", "expected a RoundSums")
    key = _int_field(sums.key, "key")
    contributors = [_int_field(r, "contributor") for r in sums.contributors]
    if len(set(contributors)) != len(contributors) or not contributors:
        raise TokenError("duplicate", "contributors must be distinct and not empty")
    patches: dict[str, Any] = {}
    for pid, patch in sums.patches.items():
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
        entry: dict[str, Any] = {"p": p, "n": n, "F": pack_array(F[:, iu, ju]), "a": pack_array(a)}
        if patch.histogram is not None:
            h = np.asarray(patch.histogram)
            if h.ndim != 2 or h.shape[0] != NUM_OUTPUTS or h.shape[1] < 1:
                raise TokenError("schema", f"patch {pid}: histogram must be (3, bins)")
            entry["bins"] = int(h.shape[1])
            entry["histogram"] = pack_array(h)
        if patch.input_range is not None:
            entry["input_range"] = _range_to_wire(patch.input_range, f"patch {pid}")
        patches[str(pid)] = entry
    wire = {"key": key, "contributors": contributors, "patches": patches}
    if bounds is not None:
        wire_to_sums(wire, bounds)
    return wire


def wire_to_sums(wire: Any, bounds: PhysicalBounds = DEFAULT_BOUNDS,
                 known: Optional[frozenset[int]] = None,
                 num_features: Optional[int] = None) -> RoundSums:
    """Validate a sum's wire form and rebuild it (F mirrored from its upper triangle). The
    physical bounds are those of ``len(contributors)`` robots' samples together."""
    where = "sum"
    key, contributors, raw = _key_and_contributors(wire, _SUM_KEYS, known, bounds, where)
    scaled = replace(bounds, max_samples=bounds.max_samples * len(contributors))
    groups: dict[int, list[tuple]] = {}   # p -> [(pid, name, n, F upper, a, histogram, range)]
    for k, patch in raw.items():
        pid, pw, p, n = _patch_header(k, patch, _SUM_PATCH_REQUIRED, _SUM_PATCH_KEYS,
                                      scaled.max_samples, bounds, where)
        if num_features is not None and p != num_features:
            raise TokenError("schema", f"{pw}: p = {p} but meta says {num_features}")
        upper = unpack_array(patch["F"], NUM_OUTPUTS * p * (p + 1) // 2, f"{pw} F")
        a = unpack_array(patch["a"], NUM_OUTPUTS * p, f"{pw} a").reshape(NUM_OUTPUTS, p)
        hist = rng = None
        if ("bins" in patch) != ("histogram" in patch):
            raise TokenError("schema", f"{pw}: bins and histogram go together")
        if "histogram" in patch:
            bins = _int_field(patch["bins"], f"{pw} bins", 1, bounds.max_bins)
            hist = unpack_array(patch["histogram"], NUM_OUTPUTS * bins, f"{pw} histogram",
                                integers=True).reshape(NUM_OUTPUTS, bins)
            _check_histogram(hist, n, pw)
            hist = hist.astype(np.int64)
        if "input_range" in patch:
            rng = _range_from_wire(patch["input_range"], bounds, pw)
        groups.setdefault(p, []).append((pid, pw, n, upper.reshape(NUM_OUTPUTS, -1), a, hist, rng))
    patches: dict[int, PatchInformation] = {}
    for p, group in groups.items():   # one vectorised conversion and check per feature count
        names = [g[1] for g in group]
        iu, ju = _triu(p)
        F = np.zeros((len(group), NUM_OUTPUTS, p, p))
        upper = np.stack([g[3] for g in group])
        F[:, :, iu, ju] = upper
        F[:, :, ju, iu] = upper
        a = np.stack([g[4] for g in group])
        _check_patches(F, a, np.array([g[2] for g in group]), scaled, names)
        for i, (pid, _, n, _, _, hist, rng) in enumerate(group):
            patches[pid] = PatchInformation(F[i], a[i], n, hist, rng)
    return RoundSums(key, contributors, {pid: patches[pid] for pid in sorted(patches)})


def checked_sums(sums: RoundSums, bounds: PhysicalBounds = DEFAULT_BOUNDS) -> RoundSums:
    """``sums`` checked as a receiver checks its wire form (``sums_to_wire`` then
    ``wire_to_sums``, the same checks and error kinds) without packing it, and in the floats a
    receiver decodes: each F block mirrored from its upper triangle, zeros without a sign.
    A robot checks its own estimate so before it adds it to any sum. Raises TokenError."""
    if not isinstance(sums, RoundSums):
        raise TokenError("schema", "expected a RoundSums")
    key = _int_field(sums.key, "key")
    contributors = tuple(_int_field(r, "contributor") for r in sums.contributors)
    if len(set(contributors)) != len(contributors) or not contributors:
        raise TokenError("duplicate", "contributors must be distinct and not empty")
    if len(contributors) > bounds.max_robots:
        raise TokenError("out_of_bounds", f"sum contributors has {len(contributors)} > {bounds.max_robots} entries")
    if len(sums.patches) > bounds.max_patches:
        raise TokenError("out_of_bounds", f"sum: {len(sums.patches)} patches > {bounds.max_patches}")
    scaled = replace(bounds, max_samples=bounds.max_samples * len(contributors))
    groups: dict[int, list[tuple]] = {}   # p -> [(pid, name, patch)]
    for pid, patch in sums.patches.items():
        pid = _int_field(int(pid) if isinstance(pid, np.integer) else pid, "patch id")
        pw = f"sum patch {pid}"
        if pid >= bounds.max_patches:
            raise TokenError("out_of_bounds", f"{pw}: id >= {bounds.max_patches}")
        F, a = np.shape(patch.F), np.shape(patch.a)
        if len(F) != 3 or F[0] != NUM_OUTPUTS or F[1] != F[2] or a != F[:2] or F[1] < 1:
            raise TokenError("schema", f"patch {pid}: F must be (3, p, p) and a (3, p)")
        if F[1] > bounds.max_features:
            raise TokenError("out_of_bounds", f"{pw} p = {F[1]} outside [1, {bounds.max_features}]")
        n = _int_field(int(patch.num_samples), "num_samples")
        if n > scaled.max_samples:
            raise TokenError("out_of_bounds", f"{pw} n = {n} outside [0, {scaled.max_samples}]")
        if patch.histogram is not None:
            h = np.shape(patch.histogram)
            if len(h) != 2 or h[0] != NUM_OUTPUTS or h[1] < 1:
                raise TokenError("schema", f"patch {pid}: histogram must be (3, bins)")
            _int_field(int(h[1]), f"{pw} bins", 1, bounds.max_bins)
        groups.setdefault(F[1], []).append((pid, pw, patch))
    patches: dict[int, PatchInformation] = {}
    for p, group in groups.items():   # vectorised over the patches of one feature count
        names = [g[1] for g in group]
        F = np.stack([np.asarray(g[2].F, dtype=float) for g in group])        # (k, 3, p, p)
        a = np.stack([np.asarray(g[2].a, dtype=float) for g in group])        # (k, 3, p)
        n = np.array([int(g[2].num_samples) for g in group])
        finite = np.isfinite(F).all(axis=(1, 2, 3)) & np.isfinite(a).all(axis=(1, 2))
        if not finite.all():
            raise TokenError("non_finite", f"{names[int(np.argmin(finite))]}: non-finite entry in F or a")
        scale = np.max(np.abs(F), axis=(2, 3), keepdims=True)
        skew = (np.abs(F - np.swapaxes(F, 2, 3)) > 1e-9 * scale).any(axis=(1, 2, 3))
        if skew.any():
            raise TokenError("schema", f"{names[int(np.argmax(skew))]}: F blocks are not symmetric")
        upper = np.triu(F)
        F = upper + np.swapaxes(np.triu(F, 1), 2, 3) + 0.0     # as decoded: mirrored, unsigned zeros
        a = a + 0.0
        _check_patches(F, a, n, scaled, names)
        for i, (pid, pw, patch) in enumerate(group):
            hist = rng = None
            if patch.histogram is not None:
                hf = np.asarray(patch.histogram).astype(float)
                if not np.all(np.isfinite(hf)):
                    raise TokenError("non_finite", f"{pw} histogram: non-finite value")
                if np.any(hf != np.rint(hf)):
                    raise TokenError("schema", f"{pw} histogram: counts must be whole numbers")
                _check_histogram(hf, int(n[i]), pw)
                hist = hf.astype(np.int64)
            if patch.input_range is not None:
                rng = _range_from_wire(_range_to_wire(patch.input_range, f"patch {pid}"), bounds, pw)
            patches[pid] = PatchInformation(F[i], a[i], int(n[i]), hist, rng)
    return RoundSums(key, contributors, {pid: patches[pid] for pid in sorted(patches)})


# --------------------------------------------------------------------------------------------
# the second pass's global model <-> wire
# --------------------------------------------------------------------------------------------
def solution_to_wire(solution: RoundSolution, bounds: Optional[PhysicalBounds] = None
                     ) -> dict[str, Any]:
    """Wire form of a round's global model; with ``bounds`` checked as a receiver would."""
    if not isinstance(solution, RoundSolution):
        raise TokenError("schema", "expected a RoundSolution")
    patches: dict[str, Any] = {}
    for pid, ps in solution.patches.items():
        pid = _int_field(int(pid) if isinstance(pid, np.integer) else pid, "patch id")
        entry: dict[str, Any] = {"n": _int_field(int(ps.num_samples), "num_samples")}
        p: Optional[int] = None
        if ps.theta is not None:
            theta = np.asarray(ps.theta, dtype=float)
            if theta.ndim != 2 or theta.shape[0] != NUM_OUTPUTS:
                raise TokenError("schema", f"patch {pid}: theta must be (3, p)")
            p = theta.shape[1]
            entry["theta"] = pack_array(theta)
        if ps.scale is not None:
            entry["scale"] = pack_array(np.asarray(ps.scale, dtype=float).reshape(NUM_OUTPUTS))
        if ps.input_range is not None:
            entry["input_range"] = _range_to_wire(ps.input_range, f"patch {pid}")
        if ps.instantaneous is not None:
            inst = np.asarray(ps.instantaneous, dtype=float)
            if inst.ndim != 2 or inst.shape[0] != NUM_OUTPUTS:
                raise TokenError("schema", f"patch {pid}: instantaneous must be (3, q)")
            entry["q"] = int(inst.shape[1])
            entry["instantaneous"] = pack_array(inst)
        if p is not None:
            entry["p"] = p
        patches[str(pid)] = entry
    wire = {"key": _int_field(solution.key, "key"),
            "contributors": [_int_field(r, "contributor") for r in solution.contributors],
            "patches": patches, "converged": bool(solution.converged)}
    if bounds is not None:
        wire_to_solution(wire, bounds)
    return wire


def wire_to_solution(wire: Any, bounds: PhysicalBounds = DEFAULT_BOUNDS,
                     known: Optional[frozenset[int]] = None) -> RoundSolution:
    """Validate a global model's wire form and rebuild it."""
    where = "result"
    key, contributors, raw = _key_and_contributors(wire, _RESULT_KEYS, known, bounds, where)
    if not isinstance(wire["converged"], bool):
        raise TokenError("schema", f"{where}: converged must be true or false")
    max_n = bounds.max_samples * len(contributors)
    patches: dict[int, PatchSolution] = {}
    for k, patch in raw.items():
        pid, pw, p, n = _patch_header(k, patch, frozenset({"n"}), _RESULT_PATCH_KEYS,
                                      max_n, bounds, where)
        ps = PatchSolution(n)
        if ("p" in patch) != ("theta" in patch):
            raise TokenError("schema", f"{pw}: p and theta go together")
        if p is not None:
            ps.theta = unpack_array(patch["theta"], NUM_OUTPUTS * p, f"{pw} theta").reshape(NUM_OUTPUTS, p)
        if "scale" in patch:
            ps.scale = unpack_array(patch["scale"], NUM_OUTPUTS, f"{pw} scale")
            if np.any(ps.scale <= 0.0) or np.any(ps.scale > bounds.max_target_abs):
                raise TokenError("out_of_bounds", f"{pw}: scale outside (0, {bounds.max_target_abs:g}]")
        if "input_range" in patch:
            ps.input_range = _range_from_wire(patch["input_range"], bounds, pw)
        if ("q" in patch) != ("instantaneous" in patch):
            raise TokenError("schema", f"{pw}: q and instantaneous go together")
        if "q" in patch:
            q = _int_field(patch["q"], f"{pw} q", 1, bounds.max_features)
            ps.instantaneous = unpack_array(patch["instantaneous"], NUM_OUTPUTS * q,
                                            f"{pw} instantaneous").reshape(NUM_OUTPUTS, q)
        for name in ("theta", "instantaneous"):
            v = getattr(ps, name)
            if v is not None and np.any(np.abs(v) > bounds.max_coefficient_abs):
                raise TokenError("out_of_bounds", f"{pw}: |{name}| > {bounds.max_coefficient_abs:g}")
        patches[pid] = ps
    return RoundSolution(key, contributors, {pid: patches[pid] for pid in sorted(patches)}, wire["converged"])


# --------------------------------------------------------------------------------------------
# token <-> text
# --------------------------------------------------------------------------------------------
def token_to_wire(token: Token, bounds: Optional[PhysicalBounds] = None) -> dict[str, Any]:
    """The JSON object of a token, without "hmac"."""
    if token.kind not in KINDS:
        raise TokenError("schema", f"kind must be one of {KINDS}")
    obj: dict[str, Any] = {
        "schema": SCHEMA, "version": VERSION, "kind": token.kind,
        "round": _int_field(token.round, "round"), "origin": _int_field(token.origin, "origin"),
        "hop": _int_field(token.hop, "hop"), "to": _int_field(token.to, "to"),
        "sender": _int_field(token.sender, "sender"),
        "ring": [_int_field(r, "ring") for r in token.ring],
        "skipped": [_int_field(r, "skipped") for r in token.skipped],
    }
    if token.kind == "collect":
        obj["sum"] = None if token.sums is None else (
            token.wire if token.wire is not None else sums_to_wire(token.sums, bounds))
    elif token.kind == "distribute":
        if token.result is None:
            raise TokenError("schema", "a distribute carries a result")
        obj["result"] = token.wire if token.wire is not None else solution_to_wire(token.result, bounds)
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
    text = canonical_json(token_to_wire(token, bounds))
    if key is not None:   # "hmac" sorts first among the top-level keys
        text = '{"hmac":"' + _mac(bytes(key), text) + '",' + text[1:]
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
    min_round: origin -> the newest round seen; a "collect" of an older round, or a
    "distribute" older than the one before it, is "stale_round".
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
        # minus its '"hmac":"<hex>"' member is the body the sender signed.
        if text.count('"hmac"') == 1:
            found = _MAC_FIELD_RE.search(text)
            if found is not None:
                mac = found.group(1) or found.group(2)
                body = text[:found.start()] + ("{" if found.group(1) else "") + text[found.end():]
                if _hmac.compare_digest(mac, _mac(bytes(key), body)):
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

    has_sum, has_result = "sum" in obj, "result" in obj
    if kind in DATA_KINDS and not ring:
        raise TokenError("schema", f"{kind} needs a non-empty ring")
    if kind == "collect" and (not has_sum or has_result):
        raise TokenError("schema", "a collect carries a sum (null or an object) and no result")
    if kind == "distribute" and (not has_result or has_sum):
        raise TokenError("schema", "a distribute carries a result and no sum")
    if kind not in DATA_KINDS and (has_sum or has_result or ring or skipped):
        raise TokenError("schema", f"{kind} carries no ring, skipped, sum or result")
    sums = result = None
    wire = None
    if kind == "collect" and obj["sum"] is not None:
        wire = obj["sum"]
        sums = wire_to_sums(wire, bounds, known, p_meta)
    elif kind == "distribute":
        wire = obj["result"]
        result = wire_to_solution(wire, bounds, known)
    token = Token(kind, rnd, origin, hop, sender, to, ring, skipped, sums, result, of,
                  None if meta is None else dict(meta), VERSION, wire=wire)
    if min_round is not None and kind in DATA_KINDS:
        floor = min_round.get(origin)
        # a model of the round before is still taken: its leader starts the next round while
        # the model is on its way
        if floor is not None and kind == "distribute":
            floor -= 1
        if floor is not None and rnd < floor:
            raise TokenError("stale_round", f"{kind} of round {rnd} of robot {origin} < {floor}", token)
    return token
