"""qrkit.log.cdr: little-endian CDR (XCDR1) encoding and column decoding, byte for byte.

Offsets in the comments count from the end of the 4-byte encapsulation header, which is where
CDR alignment is counted from.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from qrkit.config import LidarConfig
from qrkit.errors import QrkitError
from qrkit.log import messages as msg
from qrkit.log.cdr import ENCAPSULATION, CdrDecodeError, decode_columns, encode
from qrkit.sim.records import StepRecord
from qrkit.sim.reward import TERMS

HEADER = b"\x00\x01\x00\x00"


def one(kind: str, value):
    """Encode a one-field message and decode it back: (payload, decoded value)."""
    fields = (("x", kind),)
    payload = encode(fields, [value])
    return payload, decode_columns(fields, [payload])["x"][0]


# -- primitives -----------------------------------------------------------------------------


def test_encapsulation_header_is_plain_cdr_little_endian():
    assert ENCAPSULATION == HEADER
    assert encode((), []) == HEADER


@pytest.mark.parametrize(
    "kind, code, value",
    [
        ("u1", "B", 0),
        ("u1", "B", 255),
        ("?", "?", True),
        ("?", "?", False),
        ("<i4", "i", -(2**31)),
        ("<i4", "i", 2**31 - 1),
        ("<i4", "i", -1),
        ("<u4", "I", 0),
        ("<u4", "I", 2**32 - 1),
        ("<f4", "f", 1.5),
        ("<f4", "f", -0.0),
        ("<f4", "f", math.inf),
        ("<f4", "f", float(np.float32(0.1))),
        ("<f8", "d", math.pi),
        ("<f8", "d", -1e300),
        ("<f8", "d", 5e-324),
        ("<f8", "d", -math.inf),
    ],
)
def test_primitive_round_trip_and_bytes(kind, code, value):
    payload, back = one(kind, value)
    assert payload == HEADER + struct.pack("<" + code, value)
    assert type(back.item()) is type(value)
    assert back.item() == value
    assert math.copysign(1, back.item()) == math.copysign(1, value)  # -0.0 stays -0.0


def test_nan_round_trips_bit_for_bit():
    nan = struct.unpack("<d", bytes.fromhex("010000000000f87f"))[0]  # a NaN with payload bits
    payload, back = one("<f8", nan)
    assert payload == HEADER + bytes.fromhex("010000000000f87f")
    assert np.asarray(back).tobytes() == bytes.fromhex("010000000000f87f")


def test_primitive_dtypes_are_the_declared_ones():
    fields = (("a", "u1"), ("b", "?"), ("c", "<i4"), ("d", "<u4"), ("e", "<f4"), ("f", "<f8"))
    columns = decode_columns(fields, [encode(fields, [1, True, -2, 3, 4.5, 6.25])])
    assert {name: columns[name].dtype for name, _ in fields} == {
        "a": np.dtype(np.uint8), "b": np.dtype(bool), "c": np.dtype(np.int32),
        "d": np.dtype(np.uint32), "e": np.dtype(np.float32), "f": np.dtype(np.float64),
    }
    assert [columns[name][0].item() for name, _ in fields] == [1, True, -2, 3, 4.5, 6.25]


# -- strings --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, expected",
    [
        ("", "01000000" "00"),  # length counts the NUL
        ("a", "02000000" "6100"),
        ("ab", "03000000" "616200"),
        ("mono8", "06000000" "6d6f6e6f3800"),
        ("ü", "03000000" "c3bc00"),  # UTF-8 bytes, length in bytes
    ],
)
def test_string_bytes_and_round_trip(text, expected):
    payload, back = one("string", text)
    assert payload == HEADER + bytes.fromhex(expected)
    assert back == text


def test_empty_string_between_fields():
    fields = (("a", "u1"), ("s", "string"), ("b", "u1"), ("c", "<u4"))
    payload = encode(fields, [7, "", 8, 9])
    # a@0, pad 3, len@4 = 1, NUL@8, b@9, pad 2, c@12
    assert payload == HEADER + bytes.fromhex("07000000" "01000000" "00" "08" "0000" "09000000")
    columns = decode_columns(fields, [payload])
    assert columns["s"] == [""]
    assert (columns["a"][0], columns["b"][0], columns["c"][0]) == (7, 8, 9)


def test_string_length_is_aligned_to_four_after_a_string():
    fields = (("s", "string"), ("t", "string"), ("x", "<f8"))
    payload = encode(fields, ["ab", "c", 1.0])
    # len@0 = 3, "ab\0"@4, pad 1, len@8 = 2, "c\0"@12, pad 2, x@16
    assert payload == HEADER + bytes.fromhex(
        "03000000" "616200" "00" "02000000" "6300" "0000" "000000000000f03f"
    )
    columns = decode_columns(fields, [payload])
    assert (columns["s"], columns["t"], columns["x"][0]) == (["ab"], ["c"], 1.0)


# -- alignment, sequences and fixed arrays ---------------------------------------------------


def test_uint8_then_float64_pads_seven_bytes_counted_after_the_header():
    fields = (("a", "u1"), ("b", "<f8"))
    payload = encode(fields, [1, 2.0])
    # Counted from the start of the payload it would be 3 pad bytes (offset 8); CDR counts from
    # the end of the encapsulation header, so the float64 sits at offset 8 after it: 7 pad bytes.
    assert payload == HEADER + b"\x01" + b"\x00" * 7 + struct.pack("<d", 2.0)
    assert len(payload) == 20
    columns = decode_columns(fields, [payload])
    assert (columns["a"][0], columns["b"][0]) == (1, 2.0)


@pytest.mark.parametrize(
    "kind, code, alignment",
    [("<i4", "i", 4), ("<u4", "I", 4), ("<f4", "f", 4), ("<f8", "d", 8)],
)
@pytest.mark.parametrize("lead", [1, 2, 3, 5])
def test_alignment_after_bytes(kind, code, alignment, lead):
    fields = tuple((f"p{i}", "u1") for i in range(lead)) + (("x", kind),)
    payload = encode(fields, [*range(1, lead + 1), 3])
    pad = -lead % alignment
    assert payload == HEADER + bytes(range(1, lead + 1)) + b"\x00" * pad + struct.pack("<" + code, 3)
    assert decode_columns(fields, [payload])["x"][0] == 3


def test_fixed_array_has_no_count_and_is_aligned():
    fields = (("a", "u1"), ("d", "<f8[2]"), ("b", "u1"))
    payload = encode(fields, [1, np.array([0.5, -2.0]), 9])
    assert payload == HEADER + b"\x01" + b"\x00" * 7 + struct.pack("<2d", 0.5, -2.0) + b"\x09"
    columns = decode_columns(fields, [payload])
    assert columns["d"].shape == (1, 2)
    assert columns["d"].tolist() == [[0.5, -2.0]]
    assert columns["b"].tolist() == [9]


def test_fixed_array_size_is_checked():
    with pytest.raises(ValueError, match="d"):
        encode((("d", "<f8[3]"),), [np.zeros(2)])


def test_sequence_count_then_aligned_elements():
    fields = (("a", "u1"), ("v", "seq:<f8"), ("b", "u1"))
    payload = encode(fields, [1, np.array([1.5, 2.5]), 2])
    # a@0, pad 3, count@4 = 2, elements@8 (already 8-aligned), b@24
    assert payload == HEADER + bytes.fromhex("01000000" "02000000") + struct.pack("<2d", 1.5, 2.5) + b"\x02"
    columns = decode_columns(fields, [payload])
    assert columns["v"].tolist() == [[1.5, 2.5]]
    assert columns["b"].tolist() == [2]


def test_sequence_elements_padded_after_count():
    fields = (("a", "u1"), ("x", "<u4"), ("v", "seq:<f8"))
    payload = encode(fields, [1, 7, np.array([3.0])])
    # a@0, pad 3, x@4, count@8, pad 4, element@16
    assert payload == HEADER + bytes.fromhex("01000000" "07000000" "01000000" "00000000") + struct.pack("<d", 3.0)
    assert decode_columns(fields, [payload])["v"].tolist() == [[3.0]]


def test_empty_sequence_has_no_element_padding():
    fields = (("a", "u1"), ("x", "<u4"), ("v", "seq:<f8"), ("b", "u1"))
    payload = encode(fields, [1, 7, np.zeros(0), 2])
    # count@8 = 0, then b@12 directly: no alignment for elements that are not there
    assert payload == HEADER + bytes.fromhex("01000000" "07000000" "00000000" "02")
    columns = decode_columns(fields, [payload])
    assert columns["v"].shape == (1, 0)
    assert columns["b"].tolist() == [2]


def test_uint8_sequence_round_trip():
    data = np.arange(256, dtype=np.uint8)
    fields = (("s", "string"), ("data", "seq:u1"))
    payload = encode(fields, ["x", data])
    assert payload == HEADER + bytes.fromhex("02000000" "7800" "0000" "00010000") + data.tobytes()
    columns = decode_columns(fields, [payload])
    assert columns["data"].dtype == np.uint8
    np.testing.assert_array_equal(columns["data"][0], data)


def test_float32_sequence_keeps_exact_values():
    ranges = np.array([0.1, 9.999999, 10.0, 1e-7], dtype=np.float32)
    fields = (("ranges", "seq:<f4"),)
    payload = encode(fields, [ranges])
    assert payload == HEADER + struct.pack("<I", 4) + ranges.astype("<f4").tobytes()
    back = decode_columns(fields, [payload])["ranges"][0]
    assert back.dtype == np.float32
    assert back.tobytes() == ranges.tobytes()


# -- a whole message, by hand -----------------------------------------------------------------


def test_twist_stamped_hand_computed_bytes():
    payload = msg.encode_twist(1_500_000_000, (0.5, -1.0))
    expected = bytes.fromhex(
        "00010000"  # encapsulation
        "01000000"  # stamp.sec = 1                        @0
        "0065cd1d"  # stamp.nanosec = 500_000_000           @4
        "0a000000"  # frame_id length 10 ("base_link" + NUL) @8
        "626173655f6c696e6b00"  # "base_link\0"           @12
        "0000"  # pad to 8                                  @22
        "000000000000e03f"  # linear.x = 0.5                @24
        + "0000000000000000" * 4  # linear.y, linear.z, angular.x, angular.y
        + "000000000000f0bf"  # angular.z = -1.0
    )
    assert payload == expected
    assert len(payload) == 76


def test_transform_message_hand_computed_bytes():
    payload = msg.encode_transform(2_000_000_001, "odom", "base_link", (1.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    expected = (
        bytes.fromhex(
            "00010000"
            "01000000"  # transforms: one                        @0
            "02000000"  # sec = 2                                @4
            "01000000"  # nanosec = 1                            @8
            "05000000" "6f646f6d00"  # "odom\0"                @12
            "000000"  # pad to 4                                 @21
            "0a000000" "626173655f6c696e6b00"  # "base_link\0" @24
            "0000"  # pad to 8                                   @38
        )
        + struct.pack("<7d", 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # translation, rotation @40
    )
    assert payload == expected


# -- agreement with an independent implementation (rosbags) ------------------------------------

_MSG = """\
uint8 a
float64[] b
uint8 c
float64[2] d
string s
uint8[] e
bool f
int32 g
float32[] h
string t
uint32 u
float32 w
float64 x
"""
_FIELDS = (
    ("a", "u1"), ("b", "seq:<f8"), ("c", "u1"), ("d", "<f8[2]"), ("s", "string"), ("e", "seq:u1"),
    ("f", "?"), ("g", "<i4"), ("h", "seq:<f4"), ("t", "string"), ("u", "<u4"), ("w", "<f4"), ("x", "<f8"),
)


@pytest.fixture(scope="module")
def rosbags_store():
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(_MSG, "qrkit_test_msgs/msg/Mixed"))
    return store


@pytest.mark.parametrize(
    "b, h, s, t",
    [
        (np.zeros(0), np.zeros(0, np.float32), "", ""),
        (np.array([1.5]), np.array([0.25], np.float32), "a", "bcd"),
        (np.array([1.5, -2.5, 3.0]), np.zeros(0, np.float32), "ab", ""),
        (np.zeros(0), np.array([1, 2, 3], np.float32), "", "odom"),
    ],
)
def test_encoding_matches_rosbags(rosbags_store, b, h, s, t):
    cls = rosbags_store.types["qrkit_test_msgs/msg/Mixed"]
    e = np.array([5, 6, 7], np.uint8)
    d = np.array([3.0, 4.0])
    message = cls(a=1, b=b, c=2, d=d, s=s, e=e, f=True, g=-3, h=h, t=t, u=2**32 - 1, w=0.5, x=-0.125)
    theirs = bytes(rosbags_store.serialize_cdr(message, "qrkit_test_msgs/msg/Mixed"))
    ours = encode(_FIELDS, [1, b, 2, d, s, e, True, -3, h, t, 2**32 - 1, 0.5, -0.125])
    assert ours == theirs
    back = decode_columns(_FIELDS, [theirs])
    assert back["b"][0].tolist() == b.tolist()
    assert back["h"][0].tolist() == h.tolist()
    assert (back["s"], back["t"]) == ([s], [t])
    assert back["e"][0].tolist() == [5, 6, 7]
    assert back["d"][0].tolist() == [3.0, 4.0]
    assert [back[k][0].item() for k in "acfguwx"] == [1, 2, True, -3, 2**32 - 1, 0.5, -0.125]


# -- decoding many payloads -----------------------------------------------------------------


def test_decode_columns_keeps_order_across_layouts():
    fields = (("n", "<u4"), ("s", "string"), ("t", "string"), ("x", "<f8"))
    values = [
        (0, "", "", 0.5),
        (1, "success", "", 1.5),
        (2, "", "", 2.5),
        (3, "ab", "cde", 3.5),  # same payload size as the next one, different layout
        (4, "abc", "de", 4.5),
        (5, "collision", "x", 5.5),
        (6, "", "", 6.5),
    ]
    payloads = [encode(fields, list(v)) for v in values]
    assert len(payloads[3]) == len(payloads[4])
    columns = decode_columns(fields, payloads)
    assert columns["n"].tolist() == [v[0] for v in values]
    assert columns["s"] == [v[1] for v in values]
    assert columns["t"] == [v[2] for v in values]
    assert columns["x"].tolist() == [v[3] for v in values]


def test_decode_columns_of_no_payloads():
    columns = decode_columns((("n", "<u4"), ("s", "string")), [])
    assert columns["s"] == []
    assert columns["n"].shape == (0,)
    assert columns["n"].dtype == np.uint32


# -- decoder errors -------------------------------------------------------------------------


def test_cdr_decode_error_is_a_qrkit_error():
    assert issubclass(CdrDecodeError, QrkitError)


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\x00\x01",
        b"\x00\x01\x00",
        b"\x00\x00\x00\x00" + b"\x00" * 16,  # big-endian CDR
        b"\x00\x03\x00\x00" + b"\x00" * 16,  # PL_CDR_LE
        b"\x01\x00\x00\x00" + b"\x00" * 16,  # byte-swapped header
    ],
)
def test_bad_encapsulation_header(payload):
    with pytest.raises(CdrDecodeError, match="encapsulation"):
        decode_columns((("x", "<u4"),), [payload])


def _step_record() -> StepRecord:
    return StepRecord(
        step=3, sim_time_ns=1_500_000_000, pose=np.array([1.0, 2.0, 0.5]), twist=(1.0, -0.5), action=1,
        frame=np.zeros((2, 2), np.uint8), scan=np.ones(3, np.float32), goal=np.array([4.5, -0.25], np.float32),
        reward=-1.25, reward_terms={name: float(i) for i, name in enumerate(TERMS)}, terminated=True,
        truncated=False, outcome="collision", path_length=2.75,
    )


def _sample_payloads() -> dict[str, bytes]:
    record = _step_record()
    lidar = LidarConfig(beams=3)
    return {
        msg.STEP: msg.encode_step(record.sim_time_ns, 4, record),
        msg.IMAGE: msg.encode_image(10, np.arange(6, dtype=np.uint8).reshape(2, 3)),
        msg.SCAN: msg.encode_scan(10, np.array([1.0, 2.0, 3.0], np.float32), lidar, 0.5),
        msg.ODOM: msg.encode_odom(10, np.array([1.0, 2.0, 0.5]), (1.0, -0.5)),
        msg.TF: msg.encode_transform(10, "odom", "base_link", (1.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
        msg.CMD_VEL: msg.encode_twist(10, (1.0, -0.5)),
    }


@pytest.mark.parametrize("topic", [msg.STEP, msg.IMAGE, msg.SCAN, msg.ODOM, msg.TF, msg.CMD_VEL])
def test_every_truncation_raises_cdr_decode_error(topic):
    payload = _sample_payloads()[topic]
    fields = msg.FIELDS[msg.TOPIC_TYPES[topic]]
    decode_columns(fields, [payload])  # the whole payload decodes
    for size in range(len(payload)):
        with pytest.raises(CdrDecodeError):
            decode_columns(fields, [payload[:size]])


def test_truncated_payload_among_good_ones():
    payload = _sample_payloads()[msg.STEP]
    fields = msg.FIELDS["qrkit_msgs/msg/Step"]
    with pytest.raises(CdrDecodeError):
        decode_columns(fields, [payload, payload, payload[:-1], payload])


def test_string_length_zero_is_an_error():
    fields = (("s", "string"), ("x", "<u4"))
    with pytest.raises(CdrDecodeError, match="string"):
        decode_columns(fields, [HEADER + struct.pack("<I", 0) + b"\x00" * 8])


def test_string_length_past_the_end_is_an_error():
    fields = (("s", "string"),)
    with pytest.raises(CdrDecodeError, match="string"):
        decode_columns(fields, [HEADER + struct.pack("<I", 6) + b"abc\x00"])


def test_sequence_count_past_the_end_is_an_error():
    fields = (("v", "seq:<f4"),)
    with pytest.raises(CdrDecodeError, match="ends early"):
        decode_columns(fields, [HEADER + struct.pack("<I", 3) + struct.pack("<2f", 1.0, 2.0)])


def test_huge_sequence_count_is_an_error_not_an_allocation():
    fields = (("v", "seq:<f8"),)
    with pytest.raises(CdrDecodeError):
        decode_columns(fields, [HEADER + struct.pack("<I", 2**32 - 1) + b"\x00" * 12])


# -- message-level round trips ----------------------------------------------------------------


def test_step_message_round_trip():
    record = _step_record()
    columns = msg.decode(msg.STEP, [msg.encode_step(record.sim_time_ns, 4, record)])
    assert columns["time_ns"].tolist() == [1_500_000_000]
    assert columns["frame_id"] == ["base_link"]
    assert columns["episode"].tolist() == [4]
    assert columns["step"].tolist() == [3]
    assert columns["action"].tolist() == [1]
    assert columns["reward"].tolist() == [-1.25]
    assert [columns[f"reward_{name}"][0] for name in TERMS] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert (columns["terminated"].tolist(), columns["truncated"].tolist()) == ([True], [False])
    assert columns["outcome"] == ["collision"]
    assert (columns["goal_distance"][0], columns["goal_angle"][0]) == (np.float32(4.5), np.float32(-0.25))
    assert columns["path_length"].tolist() == [2.75]


def test_image_scan_odom_round_trip():
    payloads = _sample_payloads()
    image = msg.decode(msg.IMAGE, [payloads[msg.IMAGE]])
    assert (image["height"][0], image["width"][0], image["step"][0]) == (2, 3, 3)
    assert image["encoding"] == ["mono8"]
    assert image["frame_id"] == ["camera_optical_frame"]
    assert image["data"].tolist() == [[0, 1, 2, 3, 4, 5]]
    scan = msg.decode(msg.SCAN, [payloads[msg.SCAN]])
    assert scan["ranges"].tolist() == [[1.0, 2.0, 3.0]]
    assert scan["intensities"].shape == (1, 0)
    assert scan["angle_min"][0] == np.float32(-math.pi / 2)
    assert scan["angle_max"][0] == np.float32(math.pi / 2)
    assert scan["angle_increment"][0] == np.float32(math.pi / 2)
    odom = msg.decode(msg.ODOM, [payloads[msg.ODOM]])
    assert odom["frame_id"] == ["odom"]
    assert odom["child_frame_id"] == ["base_link"]
    assert odom["pose"].tolist() == [[1.0, 2.0, 0.0, 0.0, 0.0, math.sin(0.25), math.cos(0.25)]]
    assert odom["twist"].tolist() == [[1.0, 0.0, 0.0, 0.0, 0.0, -0.5]]
    assert not odom["pose_covariance"].any() and odom["pose_covariance"].shape == (1, 36)


def test_decode_rejects_foreign_content():
    two_transforms = encode(msg.FIELDS["tf2_msgs/msg/TFMessage"], [2, 0, 0, "odom", "base_link", np.zeros(7)])
    with pytest.raises(ValueError, match="one transform"):
        msg.decode(msg.TF, [two_transforms])
    fields = msg.FIELDS["sensor_msgs/msg/Image"]
    rgb = encode(fields, [0, 0, "camera_link", 1, 1, "rgb8", 0, 3, np.zeros(3, np.uint8)])
    with pytest.raises(ValueError, match="mono8"):
        msg.decode(msg.IMAGE, [rgb])


def test_layout_cache_does_not_mix_layouts():
    # the same fields with different string sizes must give different, correct payloads
    fields = (("s", "string"), ("x", "<f8"))
    a = encode(fields, ["a", 1.0])
    b = encode(fields, ["abcd", 1.0])
    assert a == HEADER + bytes.fromhex("02000000" "6100" "0000") + struct.pack("<d", 1.0)
    assert b == HEADER + bytes.fromhex("05000000" "6162636400" "00000000000000") + struct.pack("<d", 1.0)
    assert encode(fields, ["a", 1.0]) == a
