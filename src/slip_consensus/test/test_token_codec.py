"""Ring token codec: bit-exact round trip, upper triangles on the wire, canonical text, HMAC,
and one rejection per error kind (expected values computed independently of the codec)."""
import hashlib
import hmac
import json

import numpy as np
import pytest

from slip_consensus.token_codec import (
    ERROR_KINDS,
    PhysicalBounds,
    Token,
    TokenError,
    decode_token,
    encode_token,
    local_information_to_wire,
    wire_to_local_information,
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


def make_token(kind="collect", estimates=None, **kw):
    base = dict(kind=kind, round=7, origin=0, hop=2, sender=1, to=2, ring=RING, skipped=())
    base.update(kw)
    if estimates is None:
        estimates = {r: make_info(r) for r in (0, 1)} if kind in ("collect", "distribute") else {}
    return Token(estimates=estimates, **base)


def dumps(obj, key=None):
    """Independent canonical encoder (+ HMAC) for hand-made malformed objects."""
    body = {k: v for k, v in obj.items() if k != "hmac"}
    if key is not None:
        text = json.dumps(body, sort_keys=True, separators=(",", ":"))
        body["hmac"] = hmac.new(key, text.encode(), hashlib.sha256).hexdigest()
    return json.dumps(body, sort_keys=True, separators=(",", ":"))


def valid_obj():
    return json.loads(encode_token(make_token()))


def assert_info_bit_equal(got, want):
    assert got.robot == want.robot and got.fit_index == want.fit_index
    assert sorted(got.patches) == sorted(want.patches)
    for pid, pw in want.patches.items():
        pg = got.patches[pid]
        assert pg.num_samples == pw.num_samples
        assert pg.F.dtype == np.float64 and pg.F.tobytes() == pw.F.tobytes()
        assert pg.a.dtype == np.float64 and pg.a.tobytes() == pw.a.tobytes()


# ------------------------------------------------------------------------------- round trip
def test_round_trip_is_bit_exact_including_awkward_floats():
    info = make_info(3)
    patch = info.patches[4]
    # -0.0, a subnormal, 0.1 + 0.2 and 1/3 survive only with repr-exact float text
    patch.a[0, 0], patch.a[1, 1], patch.a[2, 2], patch.a[0, 3] = -0.0, 5e-324, 0.1 + 0.2, 1 / 3
    patch.F[1, 0, 1] = patch.F[1, 1, 0] = patch.F[1, 0, 1] * (1 + 2**-52)
    token = make_token(estimates={3: info, 1: make_info(1)}, meta={"features": "seed3", "p": 7})
    back = decode_token(encode_token(token, KEY), KEY, RING)
    assert (back.kind, back.round, back.origin, back.hop, back.sender, back.to) == \
        ("collect", 7, 0, 2, 1, 2)
    assert back.ring == RING and back.skipped == () and back.meta == {"features": "seed3", "p": 7}
    assert sorted(back.estimates) == [1, 3]
    assert_info_bit_equal(back.estimates[3], info)
    assert_info_bit_equal(back.estimates[1], make_info(1))
    assert np.signbit(back.estimates[3].patches[4].a[0, 0])


def test_full_cubic_round_trip_and_wire_conversion():
    info = make_info(2, fmap=FeatureMap.full(3), patches=(0, 5))
    wire = local_information_to_wire(info)
    assert_info_bit_equal(wire_to_local_information(2, json.loads(json.dumps(wire))), info)


# ------------------------------------------------------------------------------- wire layout
@pytest.mark.parametrize("fmap,p", [(FeatureMap.seed(), 7), (FeatureMap.full(3), 10)])
def test_only_upper_triangle_goes_on_the_wire(fmap, p):
    info = make_info(0, fmap=fmap, patches=(6,))
    obj = json.loads(encode_token(make_token(estimates={0: info})))
    patch = obj["estimates"]["0"]["patches"]["6"]
    assert set(patch) == {"n", "F", "a"} and patch["n"] == 200
    F = info.patches[6].F
    for b in range(3):
        expected = [F[b, i, j] for i in range(p) for j in range(i, p)]  # row-major upper
        assert patch["F"][b] == expected
        assert patch["a"][b] == list(info.patches[6].a[b])
    numbers = sum(len(r) for r in patch["F"]) + sum(len(r) for r in patch["a"])
    assert numbers == 3 * p * (p + 1) // 2 + 3 * p == {7: 105, 10: 195}[p]
    full = json.dumps({"F": F.tolist(), "a": info.patches[6].a.tolist()}, separators=(",", ":"))
    sent = json.dumps(patch, separators=(",", ":"))
    # symmetric p x p as a full matrix would cost about p^2 / (p(p+1)/2) times more for F
    assert len(sent) < 0.75 * len(full)


def test_canonical_encoding_is_stable_and_order_independent():
    a, b = make_info(0), make_info(1)
    t1 = make_token(estimates={0: a, 1: b})
    t2 = make_token(estimates={1: b, 0: a})
    text = encode_token(t1, KEY)
    assert text == encode_token(t2, KEY)
    assert encode_token(decode_token(text, KEY, RING), KEY) == text
    assert " " not in text and "\n" not in text
    pairs = json.loads(text, object_pairs_hook=lambda kv: [k for k, _ in kv])
    assert pairs == sorted(pairs)


def test_known_answer_for_a_tiny_token():
    info = LocalInformation(1, 2, {3: PatchInformation(np.full((3, 1, 1), 2.5),
                                                       np.array([[0.5], [-0.25], [-0.0]]), 4)})
    token = Token("distribute", 9, 0, 5, 1, 0, (0, 1), (2,), {1: info})
    expected = ('{"estimates":{"1":{"fit_index":2,"patches":{"3":{"F":[[2.5],[2.5],[2.5]],'
                '"a":[[0.5],[-0.25],[-0.0]],"n":4}}}},"hop":5,"kind":"distribute","origin":0,'
                '"ring":[0,1],"round":9,"schema":"slip-token","sender":1,"skipped":[2],"to":0,'
                '"version":1}')
    assert encode_token(token) == expected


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
def _mutated(path, value, key=None):
    obj = valid_obj()
    node = obj
    for k in path[:-1]:
        node = node[k]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return dumps(obj, key)


PATCH = ("estimates", "0", "patches", "0")


def _bad_cases():
    good = encode_token(make_token())
    return [
        ("truncated", good[:-7], "bad_json"),
        ("invalid", "{not json", "bad_json"),
        ("empty", "", "bad_json"),
        ("not utf-8", b"\xff\xfe{}", "bad_json"),
        ("top-level list", "[1,2]", "schema"),
        ("schema name", _mutated(("schema",), "other"), "schema"),
        ("version 2", _mutated(("version",), 2), "version"),
        ("version string", _mutated(("version",), "1"), "version"),
        ("NaN", good.replace('"n":200', '"n":NaN', 1), "non_finite"),
        ("Infinity", good.replace('"hop":2', '"hop":Infinity'), "non_finite"),
        ("-Infinity", good.replace('"hop":2', '"hop":-Infinity'), "non_finite"),
        ("overflow", good.replace('"hop":2', '"hop":1e999'), "non_finite"),
        ("dup key", good.replace('"hop":2', '"hop":2,"hop":3'), "duplicate"),
        ("nested dup", good.replace('"n":200', '"n":200,"n":200', 1), "duplicate"),
        ("ring dup", _mutated(("ring",), [0, 1, 1]), "duplicate"),
        ("unknown sender", _mutated(("sender",), 9), "unknown_robot"),
        ("unknown in ring", _mutated(("ring",), [0, 1, 7]), "unknown_robot"),
        ("unknown estimate", good.replace('"estimates":{"0"', '"estimates":{"5"'), "unknown_robot"),
        ("extra field", _mutated(("extra",), 1), "schema"),
        ("missing field", _mutated(("ring",), KeyError), "schema"),
        ("bad kind", _mutated(("kind",), "steal"), "schema"),
        ("bool n", _mutated(PATCH + ("n",), True), "schema"),
        ("string number", _mutated(PATCH + ("a",), [["1"] * 7] * 3), "schema"),
        ("short F row", _mutated(PATCH + ("F",), [[1.0] * 27] * 3), "schema"),
        ("non-canonical id", good.replace('"estimates":{"0"', '"estimates":{"00"'), "schema"),
        ("ack with payload", _mutated(("kind",), "ack"), "schema"),
        ("n over cap", _mutated(PATCH + ("n",), 10**8), "out_of_bounds"),
        ("negative round", _mutated(("round",), -1), "out_of_bounds"),
        ("huge int", _mutated(PATCH + ("a",), [[10**400] * 7] * 3), "out_of_bounds"),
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


def _patch_obj(F_full, a, n):
    p = F_full.shape[1]
    iu, ju = np.triu_indices(p)
    return {"n": n, "F": F_full[:, iu, ju].tolist(), "a": a.tolist()}


def test_physical_bounds():
    rng = np.random.default_rng(5)
    good = make_patch(rng, FeatureMap.seed())
    bounds = PhysicalBounds()
    # the seed's largest weights (1 / 1e-10) on unscaled cubic features are physical
    big = make_patch(rng, FeatureMap.seed(), n=50, weight_max=1e10)
    wire_to_local_information(0, {"fit_index": 0, "patches": {"0": _patch_obj(big.F, big.a, 50)}})

    def kind_of(F, a, n):
        with pytest.raises(TokenError) as exc:
            wire_to_local_information(0, {"fit_index": 0, "patches": {"1": _patch_obj(F, a, n)}},
                                      bounds)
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
    assert kind_of(good.F, good.a, bounds.max_samples + 1) == "out_of_bounds"
    zero = PatchInformation.zeros(7)
    wire_to_local_information(0, {"fit_index": 0, "patches": {"1": _patch_obj(zero.F, zero.a, 0)}})


def test_encoder_refuses_what_it_cannot_send_faithfully():
    info = make_info(0)
    info.patches[0].F[0, 1, 2] += 1e-3 * abs(info.patches[0].F[0, 1, 2]) + 1.0   # asymmetric
    with pytest.raises(ValueError):
        local_information_to_wire(info)
    info = make_info(0)
    info.patches[0].a[1, 1] = np.nan
    with pytest.raises(TokenError) as exc:
        encode_token(make_token(estimates={0: info}))
    assert exc.value.kind == "non_finite"
    with pytest.raises(TokenError) as exc:
        encode_token(make_token(), max_bytes=100)
    assert exc.value.kind == "too_large"


def test_stale_round_carries_the_token_and_only_applies_to_payload_kinds():
    text = encode_token(make_token(round=4), KEY)
    with pytest.raises(TokenError) as exc:
        decode_token(text, KEY, RING, min_round={0: 5})
    assert exc.value.kind == "stale_round" and exc.value.token.round == 4
    assert decode_token(text, KEY, RING, min_round={0: 4}).round == 4
    assert decode_token(text, KEY, RING, min_round={1: 9}).round == 4   # other origin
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
    info = _with_histogram(make_info(2))
    back = decode_token(encode_token(make_token(estimates={2: info}), KEY), KEY, RING)
    for pid, want in info.patches.items():
        got = back.estimates[2].patches[pid]
        assert got.histogram.dtype == np.int64 and got.histogram.shape == (3, NUM_BINS)
        assert np.array_equal(got.histogram, want.histogram)
        assert got.histogram.sum(axis=1).tolist() == [want.num_samples] * 3
        assert got.input_range.tobytes() == want.input_range.tobytes()
    # a patch without them stays without them
    plain = decode_token(encode_token(make_token()), None, RING).estimates[0].patches[0]
    assert plain.histogram is None and plain.input_range is None


@pytest.mark.parametrize("field,value,kind", [
    ("histogram", [[-1] + [0] * 96] * 3, "out_of_bounds"),
    ("histogram", [[201] + [0] * 96] * 3, "out_of_bounds"),          # more than n = 200
    ("histogram", [[150, 60] + [0] * 95] * 3, "out_of_bounds"),      # total over n
    ("histogram", [[1.0] + [0] * 96] * 3, "schema"),
    ("histogram", [[0] * 97, [0] * 97], "schema"),
    ("histogram", [[0] * 2000] * 3, "out_of_bounds"),
    ("input_range", [[5.0, 1.0], [0.0, 1.0]], "out_of_bounds"),     # min > max
    ("input_range", [[0.0, 1e9], [0.0, 1.0]], "out_of_bounds"),
    ("input_range", [[0.0, 1.0]], "schema"),
    ("other", 1, "schema"),
])
def test_optional_field_rejections(field, value, kind):
    with pytest.raises(TokenError) as exc:
        decode_token(_mutated(PATCH + (field,), value), None, RING)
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
