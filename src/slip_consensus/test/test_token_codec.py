"""Ring token codec: bit-exact round trip, packed upper triangles on the wire, canonical text,
HMAC, and one rejection per error kind (expected values computed independently of the codec)."""
import base64
import hashlib
import hmac
import json
import struct

import numpy as np
import pytest

from slip_consensus.token_codec import (
    ERROR_KINDS,
    PatchSolution,
    PhysicalBounds,
    RoundSolution,
    RoundSums,
    Token,
    TokenError,
    checked_sums,
    decode_token,
    encode_token,
    pack_array,
    solution_to_wire,
    sums_to_wire,
    unpack_array,
    wire_to_solution,
    wire_to_sums,
)
from slip_consensus.token_protocol import ProtocolConfig
from slip_estimator.features import FeatureMap
from slip_estimator.information import LocalInformation, PatchInformation

KEY = b"test-key-\x00\x01\x02-0123456789abcdef"
RING = (0, 1, 2, 3, 4)


def make_patch(rng, fmap, n=200, weight_max=1.0):
    """X'WX and X'Wy of random wheel speeds (information.py layout), exactly symmetric."""
    wl, wr = rng.uniform(0.0, 11.0, n), rng.uniform(0.0, 11.0, n)
    X = fmap.transform(wl, wr)
    W = rng.uniform(0.0, weight_max, (3, n))
    Y = rng.normal(0.0, 0.3, (3, n))
    F = np.stack([X.T @ (W[k][:, None] * X) for k in range(3)])
    F = 0.5 * (F + np.swapaxes(F, 1, 2))   # (x + y) / 2 is exactly symmetric in floating point
    a = np.stack([X.T @ (W[k] * Y[k]) for k in range(3)])
    return PatchInformation(F, a, n)


def make_info(robot, seed=0, fmap=None, patches=(0, 4, 8), fit_index=3):
    rng = np.random.default_rng(seed + 1000 * robot)
    fmap = fmap or FeatureMap.seed()
    return LocalInformation(robot, fit_index, {pid: make_patch(rng, fmap) for pid in patches})


def make_sums(robots=(0, 1), **kw):
    total = RoundSums.of(make_info(robots[0], **kw))
    for r in robots[1:]:
        total = total.plus(make_info(r, **kw))
    return total


def make_solution(p=7, patches=(0, 4), key=3, contributors=(0, 1, 2)):
    rng = np.random.default_rng(11)
    return RoundSolution(key, contributors, {
        pid: PatchSolution(600, rng.normal(0.0, 0.1, (3, p)), np.array([0.01, 0.02, 0.005]),
                           np.array([[1.5, 10.0], [2.0, 9.5]])) for pid in patches})


def make_token(kind="collect", sums="default", result="default", **kw):
    base = dict(kind=kind, round=7, origin=0, hop=2, sender=1, to=2, ring=RING, skipped=())
    base.update(kw)
    if sums == "default":
        sums = make_sums() if kind == "collect" else None
    if result == "default":
        result = make_solution() if kind == "distribute" else None
    return Token(sums=sums, result=result, **base)


def dumps(obj, key=None):
    """Independent canonical encoder (+ HMAC) for hand-made malformed objects."""
    body = {k: v for k, v in obj.items() if k != "hmac"}
    if key is not None:
        text = json.dumps(body, sort_keys=True, separators=(",", ":"))
        body["hmac"] = hmac.new(key, text.encode(), hashlib.sha256).hexdigest()
    return json.dumps(body, sort_keys=True, separators=(",", ":"))


def valid_obj():
    return json.loads(encode_token(make_token()))


def independent_pack(values):
    """The packed-array text, from its definition (mask bits, then little-endian doubles)."""
    flat = [float(v) for v in np.asarray(values).ravel()]
    bits = "".join("1" if v != 0.0 else "0" for v in flat)
    bits += "0" * (-len(bits) % 8)
    mask = bytes(int(bits[i:i + 8], 2) for i in range(0, len(bits), 8))
    values = b"".join(struct.pack("<d", v) for v in flat if v != 0.0)
    return base64.b64encode(mask).decode() + "." + base64.b64encode(values).decode()


def assert_patches_bit_equal(got, want):
    assert sorted(got) == sorted(want)
    for pid, pw in want.items():
        pg = got[pid]
        assert pg.num_samples == pw.num_samples
        assert pg.F.dtype == np.float64 and pg.F.tobytes() == pw.F.tobytes()
        assert pg.a.dtype == np.float64 and pg.a.tobytes() == pw.a.tobytes()


# ------------------------------------------------------------------------------- round trip
def test_sum_round_trip_is_bit_exact_including_awkward_floats():
    sums = make_sums((3, 1))
    patch = sums.patches[4]
    # a subnormal, 0.1 + 0.2, 1/3 and a last-bit difference survive exactly
    patch.a[1, 1], patch.a[2, 2], patch.a[0, 3] = 5e-324, 0.1 + 0.2, 1 / 3
    patch.F[1, 0, 1] = patch.F[1, 1, 0] = patch.F[1, 0, 1] * (1 + 2**-52)
    token = make_token(sums=sums, meta={"features": "seed3", "p": 7})
    back = decode_token(encode_token(token, KEY), KEY, RING)
    assert (back.kind, back.round, back.origin, back.hop, back.sender, back.to) == \
        ("collect", 7, 0, 2, 1, 2)
    assert back.ring == RING and back.skipped == () and back.meta == {"features": "seed3", "p": 7}
    assert back.sums.key == 3 and back.sums.contributors == (3, 1)
    assert_patches_bit_equal(back.sums.patches, sums.patches)


def test_the_sum_is_the_contributions_added_in_order():
    a, b, c = make_info(0), make_info(1), make_info(2)
    total = RoundSums.of(a).plus(b).plus(c)
    for pid in a.patches:
        want = (a.patches[pid].F + b.patches[pid].F) + c.patches[pid].F
        assert total.patches[pid].F.tobytes() == want.tobytes()
        assert total.patches[pid].num_samples == 600
    with pytest.raises(ValueError):
        total.plus(make_info(1))                       # a robot is in a sum once
    with pytest.raises(ValueError):
        total.plus(make_info(4, fit_index=9))          # one key per sum


def test_result_round_trip_is_bit_exact():
    sol = make_solution()
    sol.patches[9] = PatchSolution(0)                  # a patch the sum did not determine
    sol.patches[4].instantaneous = np.arange(1.0, 31.0).reshape(3, 10) / 7
    back = decode_token(encode_token(make_token("distribute", result=sol), KEY), KEY, RING).result
    assert back.key == 3 and back.contributors == (0, 1, 2)
    for pid, want in sol.patches.items():
        got = back.patches[pid]
        assert got.num_samples == want.num_samples
        for name in ("theta", "scale", "input_range", "instantaneous"):
            w, g = getattr(want, name), getattr(got, name)
            assert (w is None and g is None) or np.asarray(w, float).tobytes() == g.tobytes(), name


def test_full_cubic_wire_conversion():
    sums = make_sums((2,), fmap=FeatureMap.full(3), patches=(0, 5))
    back = wire_to_sums(json.loads(json.dumps(sums_to_wire(sums))))
    assert_patches_bit_equal(back.patches, sums.patches)


# ------------------------------------------------------------------------------- wire layout
def test_packed_arrays_are_their_definition():
    values = np.array([0.0, -2.5, 1 / 3, 0.0, 5e-324, 0.0, 0.0, 0.0, 7.0, 0.0])
    text = pack_array(values)
    assert text == independent_pack(values)
    assert unpack_array(text, values.size, "x").tobytes() == values.tobytes()
    assert pack_array(np.zeros(16)) == "AAA=."                        # zeros cost one bit each
    assert unpack_array(pack_array([-0.0]), 1, "x").tolist() == [0.0]  # -0.0 travels as 0.0


@pytest.mark.parametrize("fmap,p", [(FeatureMap.seed(), 7), (FeatureMap.full(3), 10)])
def test_only_upper_triangle_goes_on_the_wire(fmap, p):
    sums = make_sums((0,), fmap=fmap, patches=(6,))
    obj = json.loads(encode_token(make_token(sums=sums)))
    patch = obj["sum"]["patches"]["6"]
    assert set(patch) == {"p", "n", "F", "a"} and (patch["p"], patch["n"]) == (p, 200)
    F = sums.patches[6].F
    upper = [F[b, i, j] for b in range(3) for i in range(p) for j in range(i, p)]  # row-major
    assert patch["F"] == independent_pack(upper)
    assert patch["a"] == independent_pack(sums.patches[6].a)
    assert len(upper) + sums.patches[6].a.size == 3 * p * (p + 1) // 2 + 3 * p == {7: 105, 10: 195}[p]
    # the upper triangle at about 10.7 characters a number, against the full blocks as decimal
    # text (about 19 a number)
    decimal = json.dumps({"F": F.tolist(), "a": sums.patches[6].a.tolist()}, separators=(",", ":"))
    assert len(json.dumps(patch, separators=(",", ":"))) < 0.45 * len(decimal)


def test_canonical_encoding_is_stable_and_signed_first():
    text = encode_token(make_token(), KEY)
    assert encode_token(decode_token(text, KEY, RING), KEY) == text
    assert " " not in text and "\n" not in text and text.startswith('{"hmac":"')
    pairs = json.loads(text, object_pairs_hook=lambda kv: [k for k, _ in kv])
    assert pairs == sorted(pairs)


def test_known_answer_for_a_tiny_token():
    sol = RoundSolution(2, (1,), {3: PatchSolution(4, np.array([[0.5], [-0.25], [2.0]]))})
    token = Token("distribute", 9, 0, 5, 1, 2, (0, 1, 2), (), result=sol)
    theta = independent_pack([0.5, -0.25, 2.0])
    expected = ('{"hop":5,"kind":"distribute","origin":0,"result":{"contributors":[1],"converged":false,"key":2,'
                '"patches":{"3":{"n":4,"p":1,"theta":"' + theta + '"}}},"ring":[0,1,2],"round":9,'
                '"schema":"slip-token","sender":1,"skipped":[],"to":2,"version":3}')
    assert encode_token(token) == expected
    assert json.loads(encode_token(make_token("collect", sums=None)))["sum"] is None


# ------------------------------------------------------------------------------- HMAC
def test_hmac_is_sha256_over_the_canonical_rest():
    text = encode_token(make_token(), KEY)
    obj = json.loads(text)
    mac = obj.pop("hmac")
    body = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    assert mac == hmac.new(KEY, body.encode(), hashlib.sha256).hexdigest()
    assert "hmac" not in json.loads(encode_token(make_token()))


def test_signature_failures_and_key_never_leaks():
    text = encode_token(make_token(), KEY)
    errors = []
    for bad, key, kind in [
        (encode_token(make_token()), KEY, "unsigned"),
        (text, b"another-key", "bad_signature"),
        (text.replace('"hop":2', '"hop":3'), KEY, "bad_signature"),
        (json.dumps(dict(json.loads(text), hmac="zz"), sort_keys=True), KEY, "bad_signature"),
    ]:
        with pytest.raises(TokenError) as exc:
            decode_token(bad, key, RING)
        assert exc.value.kind == kind
        errors.append(exc.value)
    for e in errors:
        for rendering in (str(e), repr(e), e.message):
            assert KEY.decode("latin-1") not in rendering and KEY.hex() not in rendering
    assert "test-key" not in repr(ProtocolConfig(key=KEY))
    decode_token(text, KEY, RING)   # the untouched text is fine


# ------------------------------------------------------------------------------- rejections
def _mutated(path, value, key=None, obj=None):
    obj = obj or valid_obj()
    node = obj
    for k in path[:-1]:
        node = node[k]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return dumps(obj, key)


PATCH = ("sum", "patches", "0")


def _result_obj():
    return json.loads(encode_token(make_token("distribute", ring=RING, sender=1, to=2)))


RESULT = ("result", "patches", "0")


def _bad_cases():
    good = encode_token(make_token())
    F = valid_obj()["sum"]["patches"]["0"]["F"]
    mask, values = F.split(".")
    return [
        ("truncated", good[:-7], "bad_json"),
        ("invalid", "{not json", "bad_json"),
        ("empty", "", "bad_json"),
        ("not utf-8", b"\xff\xfe{}", "bad_json"),
        ("top-level list", "[1,2]", "schema"),
        ("schema name", _mutated(("schema",), "other"), "schema"),
        ("version 1", _mutated(("version",), 1), "version"),
        ("version string", _mutated(("version",), "2"), "version"),
        ("NaN", good.replace('"n":400', '"n":NaN', 1), "non_finite"),
        ("Infinity", good.replace('"hop":2', '"hop":Infinity'), "non_finite"),
        ("-Infinity", good.replace('"hop":2', '"hop":-Infinity'), "non_finite"),
        ("overflow", good.replace('"hop":2', '"hop":1e999'), "non_finite"),
        ("packed inf", _mutated(PATCH + ("a",), independent_pack([np.inf] + [1.0] * 20)), "non_finite"),
        ("dup key", good.replace('"hop":2', '"hop":2,"hop":3'), "duplicate"),
        ("nested dup", good.replace('"n":400', '"n":400,"n":400', 1), "duplicate"),
        ("ring dup", _mutated(("ring",), [0, 1, 1]), "duplicate"),
        ("contributor twice", _mutated(("sum", "contributors"), [0, 0]), "duplicate"),
        ("unknown sender", _mutated(("sender",), 9), "unknown_robot"),
        ("unknown in ring", _mutated(("ring",), [0, 1, 7]), "unknown_robot"),
        ("unknown contributor", _mutated(("sum", "contributors"), [0, 5]), "unknown_robot"),
        ("extra field", _mutated(("extra",), 1), "schema"),
        ("missing field", _mutated(("ring",), KeyError), "schema"),
        ("collect without sum", _mutated(("sum",), KeyError), "schema"),
        ("collect with result", _mutated(("result",), _result_obj()["result"]), "schema"),
        ("distribute without result", _mutated(("result",), KeyError, obj=_result_obj()), "schema"),
        ("bad kind", _mutated(("kind",), "steal"), "schema"),
        ("bool n", _mutated(PATCH + ("n",), True), "schema"),
        ("numbers as a list", _mutated(PATCH + ("a",), [[1.0] * 7] * 3), "schema"),
        ("short F", _mutated(PATCH + ("F",), independent_pack([1.0] * 80)), "schema"),
        ("mask pad bits", _mutated(PATCH + ("a",), "////." + base64.b64encode(b"\0" * 8 * 24).decode()),
         "schema"),
        ("not base64", _mutated(PATCH + ("F",), mask + ".!!!!"), "schema"),
        ("zero among values", _mutated(PATCH + ("a",), independent_pack([1.0] * 21).split(".")[0] + "."
                                       + base64.b64encode(struct.pack("<21d", *([0.0] + [1.0] * 20))).decode()),
         "schema"),
        ("no contributors", _mutated(("sum", "contributors"), []), "schema"),
        ("non-canonical id", good.replace('"patches":{"0"', '"patches":{"00"'), "schema"),
        ("ack with payload", _mutated(("kind",), "ack"), "schema"),
        ("n over cap", _mutated(PATCH + ("n",), 10**8 * 3), "out_of_bounds"),
        ("negative round", _mutated(("round",), -1), "out_of_bounds"),
        ("huge p", _mutated(PATCH + ("p",), 10**4), "out_of_bounds"),
        ("theta without p", _mutated(RESULT + ("p",), KeyError, obj=_result_obj()), "schema"),
        ("scale not positive", _mutated(RESULT + ("scale",), independent_pack([0.01, -0.02, 0.1]),
                                        obj=_result_obj()), "out_of_bounds"),
        ("theta over cap", _mutated(RESULT + ("theta",), independent_pack([1e13] * 21),
                                    obj=_result_obj()), "out_of_bounds"),
    ]


@pytest.mark.parametrize("name,text,kind", _bad_cases(), ids=[c[0] for c in _bad_cases()])
def test_each_malformed_input_has_its_kind(name, text, kind):
    assert kind in ERROR_KINDS
    with pytest.raises(TokenError) as exc:
        decode_token(text, None, RING)
    assert exc.value.kind == kind, exc.value


def test_size_is_checked_before_parsing():
    good = encode_token(make_token())
    with pytest.raises(TokenError) as exc:
        decode_token(good, None, RING, max_bytes=len(good) - 1)
    assert exc.value.kind == "too_large"
    # unparsable and deeply nested: still "too_large", so the parser never saw it
    with pytest.raises(TokenError) as exc:
        decode_token("[" * 5000, None, RING, max_bytes=4096)
    assert exc.value.kind == "too_large"
    # multi-byte characters count as bytes
    with pytest.raises(TokenError) as exc:
        decode_token("\u00e9" * 3000, None, RING, max_bytes=4096)
    assert exc.value.kind == "too_large"
    assert decode_token(good, None, RING, max_bytes=len(good)).round == 7


def _sum_wire(F_full, a, n, contributors=(0,)):
    p = F_full.shape[1]
    iu, ju = np.triu_indices(p)
    return {"key": 0, "contributors": list(contributors),
            "patches": {"1": {"p": p, "n": n, "F": independent_pack(F_full[:, iu, ju]),
                              "a": independent_pack(a)}}}


def test_physical_bounds_hold_for_sums():
    rng = np.random.default_rng(5)
    good = make_patch(rng, FeatureMap.seed())
    bounds = PhysicalBounds()
    # the seed's largest weights (1 / 1e-10) on unscaled cubic features are physical
    big = make_patch(rng, FeatureMap.seed(), n=50, weight_max=1e10)
    wire_to_sums(_sum_wire(big.F, big.a, 50))

    def kind_of(F, a, n, contributors=(0,)):
        with pytest.raises(TokenError) as exc:
            wire_to_sums(_sum_wire(F, a, n, contributors), bounds)
        return exc.value.kind

    F = good.F.copy()
    F[0, 2, 2] = -1.0
    assert kind_of(F, good.a, 200) == "out_of_bounds"                   # negative diagonal
    F = good.F.copy()
    F[1, 0, 3] = F[1, 3, 0] = 1.01 * np.sqrt(F[1, 0, 0] * F[1, 3, 3])
    assert kind_of(F, good.a, 200) == "out_of_bounds"                   # Cauchy-Schwarz
    f_max, a_max = bounds.entry_bounds(200)
    assert f_max == 200 * 1e10 * 1e4 ** 2 and a_max == 200 * 1e10 * 1e4 * 10.0
    a = good.a.copy()
    a[2, 1] = 1.5 * a_max
    assert kind_of(good.F, a, 200) == "out_of_bounds"                   # |a| over n-scaled bound
    F = np.zeros_like(good.F)
    F[0, 0, 0] = 3 * bounds.entry_bounds(1)[0]
    assert kind_of(F, np.zeros_like(good.a), 1) == "out_of_bounds"      # |F| over n-scaled bound
    assert kind_of(good.F, good.a, 0) == "out_of_bounds"                # n = 0 must be all zeros
    # n is bounded per contributor: one robot's cap, or k robots' together
    assert kind_of(good.F, good.a, bounds.max_samples + 1) == "out_of_bounds"
    wire_to_sums(_sum_wire(good.F, good.a, bounds.max_samples + 1, contributors=(0, 1)))
    zero = PatchInformation.zeros(7)
    wire_to_sums(_sum_wire(zero.F, zero.a, 0))


def test_a_robot_checks_its_own_sum_as_a_receiver_decodes_it():
    """checked_sums: the floats of the wire round trip, bit for bit, and the same refusals."""
    sums = RoundSums.of(_with_histogram(make_info(2)))
    p0 = sums.patches[0]
    p0.F[0, 0, 1] = p0.F[0, 0, 1] * (1 + 1e-12)                # asymmetric in the last bits
    p0.a[1, 2] = -0.0
    want = wire_to_sums(sums_to_wire(sums), PhysicalBounds())
    got = checked_sums(sums, PhysicalBounds())
    assert got.key == want.key and got.contributors == want.contributors
    assert list(got.patches) == list(want.patches)
    for pid, w in want.patches.items():
        g = got.patches[pid]
        assert g.F.tobytes() == w.F.tobytes() and g.a.tobytes() == w.a.tobytes()   # signs of zeros too
        assert g.num_samples == w.num_samples and g.histogram.dtype == w.histogram.dtype
        assert np.array_equal(g.histogram, w.histogram)
        assert g.input_range.tobytes() == w.input_range.tobytes()
    rng = np.random.default_rng(5)
    good = make_patch(rng, FeatureMap.seed())

    def kinds(F, a, n, **extra):
        out = []
        for check in (lambda s: wire_to_sums(sums_to_wire(s), PhysicalBounds()),
                      lambda s: checked_sums(s, PhysicalBounds())):
            with pytest.raises(TokenError) as exc:
                check(RoundSums(3, (0,), {0: PatchInformation(F, a, n, **extra)}))
            out.append(exc.value.kind)
        return out

    F = good.F.copy()
    F[0, 2, 2] = -1.0
    assert kinds(F, good.a, 200) == ["out_of_bounds"] * 2                 # negative diagonal
    F = good.F.copy()
    F[1, 0, 3] = F[1, 3, 0] = 1.01 * np.sqrt(F[1, 0, 0] * F[1, 3, 3])
    assert kinds(F, good.a, 200) == ["out_of_bounds"] * 2                 # Cauchy-Schwarz
    assert kinds(good.F, good.a, 0) == ["out_of_bounds"] * 2              # n = 0 must be all zeros
    assert kinds(good.F, good.a, PhysicalBounds().max_samples + 1) == ["out_of_bounds"] * 2
    a = good.a.copy()
    a[0, 0] = np.inf
    assert kinds(good.F, a, 200) == ["non_finite"] * 2
    hist = np.zeros((3, 97), dtype=np.int64)
    hist[:, 0] = 201
    assert kinds(good.F, good.a, 200, histogram=hist) == ["out_of_bounds"] * 2   # counts over n
    assert kinds(good.F, good.a, 200, input_range=np.array([[5.0, 1.0], [0.0, 1.0]])) == ["out_of_bounds"] * 2


def test_encoder_refuses_what_it_cannot_send_faithfully():
    sums = make_sums((0,))
    sums.patches[0].F[0, 1, 2] += 1e-3 * abs(sums.patches[0].F[0, 1, 2]) + 1.0   # asymmetric
    with pytest.raises(ValueError):
        sums_to_wire(sums)
    sums = make_sums((0,))
    sums.patches[0].a[1, 1] = np.nan
    with pytest.raises(TokenError) as exc:
        encode_token(make_token(sums=sums))
    assert exc.value.kind == "non_finite"
    with pytest.raises(TokenError) as exc:
        encode_token(make_token(), max_bytes=100)
    assert exc.value.kind == "too_large"
    with pytest.raises(TokenError):
        solution_to_wire(make_solution(), PhysicalBounds(max_coefficient_abs=1e-6))


def test_stale_round_carries_the_token_and_spares_the_previous_model():
    text = encode_token(make_token(round=4), KEY)
    with pytest.raises(TokenError) as exc:
        decode_token(text, KEY, RING, min_round={0: 5})
    assert exc.value.kind == "stale_round" and exc.value.token.round == 4
    assert decode_token(text, KEY, RING, min_round={0: 4}).round == 4
    assert decode_token(text, KEY, RING, min_round={1: 9}).round == 4   # other origin
    model = encode_token(make_token("distribute", round=4), KEY)
    assert decode_token(model, KEY, RING, min_round={0: 5}).round == 4  # the round before
    with pytest.raises(TokenError) as exc:
        decode_token(model, KEY, RING, min_round={0: 6})
    assert exc.value.kind == "stale_round"
    ack = encode_token(make_token("ack", round=1, of="collect", ring=()), KEY)
    assert decode_token(ack, KEY, RING, min_round={0: 5}).kind == "ack"


# ------------------------------------------------------------------------------- optional fields
def _with_histogram(info, seed=3):
    from slip_estimator.fleet_irls import residual_histogram
    rng = np.random.default_rng(seed)
    for pid, patch in info.patches.items():
        r = rng.standard_cauchy((3, patch.num_samples)) * 1e-3
        patch.histogram = residual_histogram(r)
        patch.input_range = np.array([[1.5 + 0.1 * pid, 10.25], [0.0, 11.0 / 3.0]])
    return info


def test_histogram_and_input_range_travel_bit_exactly():
    from slip_estimator.fleet_irls import NUM_BINS
    sums = RoundSums.of(_with_histogram(make_info(2)))
    back = decode_token(encode_token(make_token(sums=sums), KEY), KEY, RING).sums
    for pid, want in sums.patches.items():
        got = back.patches[pid]
        assert got.histogram.dtype == np.int64 and got.histogram.shape == (3, NUM_BINS)
        assert np.array_equal(got.histogram, want.histogram)
        assert got.histogram.sum(axis=1).tolist() == [want.num_samples] * 3
        assert got.input_range.tobytes() == want.input_range.tobytes()
    # a patch without them stays without them
    plain = decode_token(encode_token(make_token()), None, RING).sums.patches[0]
    assert plain.histogram is None and plain.input_range is None


def _hist(rows):
    return independent_pack(np.array(rows, dtype=float))


@pytest.mark.parametrize("fields,kind", [
    ({"bins": 97, "histogram": _hist([[-1] + [0] * 96] * 3)}, "out_of_bounds"),
    ({"bins": 97, "histogram": _hist([[401] + [0] * 96] * 3)}, "out_of_bounds"),   # over n = 400
    ({"bins": 97, "histogram": _hist([[300, 110] + [0] * 95] * 3)}, "out_of_bounds"),  # total over n
    ({"bins": 97, "histogram": _hist([[1.5] + [0] * 96] * 3)}, "schema"),
    ({"bins": 97, "histogram": _hist([[0] * 97] * 2)}, "schema"),
    ({"histogram": _hist([[0] * 97] * 3)}, "schema"),                              # no bins
    ({"bins": 2000, "histogram": _hist([[0] * 2000] * 3)}, "out_of_bounds"),
    ({"input_range": [[5.0, 1.0], [0.0, 1.0]]}, "out_of_bounds"),     # min > max
    ({"input_range": [[0.0, 1e9], [0.0, 1.0]]}, "out_of_bounds"),
    ({"input_range": [[0.0, 1.0]]}, "schema"),
    ({"other": 1}, "schema"),
])
def test_optional_field_rejections(fields, kind):
    obj = valid_obj()
    obj["sum"]["patches"]["0"].update(fields)
    with pytest.raises(TokenError) as exc:
        decode_token(dumps(obj), None, RING)
    assert exc.value.kind == kind


def test_non_ascii_and_odd_text_never_raise_anything_but_token_error():
    signed = encode_token(make_token(meta={"features": "seed3", "p": 7}), KEY)
    odd = [signed.replace("seed3", "s\u00e9ed3"), signed.replace("seed3", "\\u00e9"),
           signed.replace('"hmac":"', '"hmac":"\u00e9'), "\ud800", "\u00e9" * 10,
           signed[: len(signed) // 2], "null", "[]", "{}", '"x"', "1e999"]
    for text in odd:
        with pytest.raises(TokenError):      # tampered or garbage: refused with a kind
            decode_token(text, KEY, RING)
        try:                                 # unsigned reader: valid ones may pass, nothing else
            decode_token(text, None, RING)
        except TokenError:
            pass


def test_solution_wire_conversion_checks_as_a_receiver_would():
    wire = solution_to_wire(make_solution(), PhysicalBounds())
    back = wire_to_solution(json.loads(json.dumps(wire)))
    assert back.patches[0].theta.tobytes() == make_solution().patches[0].theta.tobytes()
