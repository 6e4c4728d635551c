"""The CAN codec against the ICD, the DBC and cantools (no bus needed)."""

from __future__ import annotations

import math
import random
import subprocess
import sys
import textwrap

import cantools
import pytest

from flightsw.base.icd import FIN_CMD_LIMIT_RAD, FIN_CMD_QUANTUM_RAD
from flightsw.devices import can_codec as cf
from flightsw.devices import can_crc, can_receiver, link
from flightsw.devices import can_icd as icd

N_RANDOM = 3000


def reference_crc8_sae_j1850(data: bytes) -> int:
    """Bit-by-bit CRC-8/SAE-J1850, independent of the module's table."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def reference_frame_crc(frame_id: int, data: bytes) -> int:
    return reference_crc8_sae_j1850(frame_id.to_bytes(2, "little") + bytes(data[:7]))


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(cf.DBC_PATH))


@pytest.fixture
def rng():
    return random.Random(20060101)


# --- CRC ----------------------------------------------------------------------
def test_crc_check_value():
    # icd.md and the reveng catalogue: check("123456789") = 0x4B.
    assert can_crc.crc8_sae_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize(
    "data_hex, crc",
    [
        # AUTOSAR SWS CRC Library, Crc_CalculateCRC8 (SAE J1850) examples.
        ("00000000", 0x59),
        ("F20183", 0x37),
        ("0FAA0055", 0x79),
        ("00FF5511", 0xB8),
        ("332255AABBCCDDEEFF", 0xCB),
        ("926B55", 0x8C),
        ("FFFFFFFF", 0x74),
    ],
)
def test_crc_known_vectors(data_hex, crc):
    assert can_crc.crc8_sae_j1850(bytes.fromhex(data_hex)) == crc


def test_crc_table_matches_bitwise_reference(rng):
    for _ in range(500):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 12)))
        assert can_crc.crc8_sae_j1850(data) == reference_crc8_sae_j1850(data)


def test_frame_crc_covers_identifier_little_endian_then_bytes_0_to_6(rng):
    data = bytes(rng.randrange(256) for _ in range(8))
    for frame_id in (cf.GYRO_PITCH_RATE_ID, cf.FIN_CMD_ID, 0x701, 0x7FF, 0x001):
        assert can_crc.frame_crc(frame_id, data) == reference_frame_crc(frame_id, data)
    # Byte 7 is not covered; the identifier is.
    assert can_crc.frame_crc(0x100, data[:7] + b"\x00") == can_crc.frame_crc(0x100, data[:7] + b"\xff")
    # Ids 0x100 and 0x101 differ in one bit, which a CRC always detects.
    assert can_crc.frame_crc(0x100, data) != can_crc.frame_crc(0x101, data)


def test_frame_crc_refuses_bad_input():
    with pytest.raises(ValueError, match="11-bit"):
        can_crc.frame_crc(0x800, bytes(8))
    with pytest.raises(ValueError, match="bytes 0..6"):
        can_crc.frame_crc(0x100, bytes(6))


# --- DBC --------------------------------------------------------------------------
def test_dbc_matches_icd(db):
    assert {node.name for node in db.nodes} == {"FCC", "GYRO", "FIN_SERVOS"}
    ids = {m.frame_id: m for m in db.messages}
    assert set(ids) == {0x100, 0x101, 0x102, 0x701, 0x702, 0x703}
    gyro = ids[0x100]
    rate = gyro.get_signal_by_name("pitch_rate")
    assert (rate.start, rate.length, rate.is_signed, rate.scale, rate.unit) == (0, 32, True, 1e-6, "rad/s")
    for name, start in (("status_valid", 40), ("status_sensor_fault", 41), ("status_over_range", 42)):
        bit = gyro.get_signal_by_name(name)
        assert (bit.start, bit.length) == (start, 1) and bit.choices
    for frame_id in (0x101, 0x102):
        for i in range(4):
            fin = ids[frame_id].get_signal_by_name(f"fin{i + 1}")
            assert (fin.start, fin.length, fin.is_signed, fin.scale, fin.unit) == (12 * i, 12, True, 1e-4, "rad")
            assert (fin.minimum, fin.maximum) == (-0.2047, 0.2047)
        assert ids[frame_id].get_signal_by_name("seq").start == 48
    for node in (1, 2, 3):
        status = ids[0x700 + node]
        state = status.get_signal_by_name("state")
        assert (state.start, state.length) == (32, 8)
        assert {int(k): str(v) for k, v in state.choices.items()} == {
            0: "boot",
            1: "operational",
            2: "degraded",
            3: "fault",
        }
        assert status.get_signal_by_name("uptime").unit == "s"
    # icd.md rates: gyro 100 Hz, FIN_CMD per 10 ms cycle, FIN_POS 100 Hz, NODE_STATUS 1 Hz.
    assert {m.frame_id: m.cycle_time for m in db.messages} == {
        0x100: 10, 0x101: 10, 0x102: 10, 0x701: 1000, 0x702: 1000, 0x703: 1000
    }
    for message in db.messages:
        assert message.length == 8
        assert all(s.byte_order == "little_endian" for s in message.signals)
        crc = message.get_signal_by_name("crc")
        assert (crc.start, crc.length) == (56, 8)


def test_dbc_comment_defines_fin_numbering_and_sign(db):
    comment = db.get_message_by_name("FIN_CMD").comment
    for phrase in (
        "fin1 is upper-right",
        "fin2 lower-right",
        "fin3 lower-left",
        "fin4 upper-left",
        "looking forward from behind",
        "right-hand rule",
        "(+d, +d, -d, -d)",
    ):
        assert phrase in comment


def test_codec_constants_come_from_dbc():
    assert icd.FIN_ENCODING_LIMIT_RAD == 0.2047
    assert icd.FIN_QUANTUM_RAD == 1e-4
    assert [cf.node_status_id(n) for n in link.NodeId] == [0x701, 0x702, 0x703]
    with pytest.raises(ValueError, match="not an ICD node"):
        cf.node_status_id(4)


def test_shipped_dbc_carries_the_icd_fin_range_and_quantum():
    """The config and the MAVLink parameters are bounded by flightsw.base.icd; the frames by the DBC."""
    codec = cf.load_codec(cf.DBC_PATH)
    assert codec.fin_encoding_limit_rad == FIN_CMD_LIMIT_RAD
    assert codec.fin_quantum_rad == FIN_CMD_QUANTUM_RAD


def test_importing_the_devices_does_not_parse_the_dbc():
    """The DBC is parsed (and cantools imported) on the codec's first use, not at import."""
    probe = textwrap.dedent("""
        import sys
        import flightsw.devices.can_codec as codec
        import flightsw.devices.can_icd as icd
        import flightsw.devices.can_link, flightsw.devices.can_receiver, flightsw.devices.link
        assert codec._icd_codec is None and "cantools" not in sys.modules, "parsed at import"
        assert icd.FIN_QUANTUM_RAD == 1e-4
        assert codec._icd_codec is icd.CODEC and "cantools" in sys.modules
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


# --- round trips ------------------------------------------------------------------
def test_gyro_round_trip(rng):
    for _ in range(N_RANDOM):
        rate = rng.uniform(-30.0, 30.0)
        seq = rng.randrange(256)
        flags = [rng.random() < 0.5 for _ in range(3)]
        data = icd.encode_gyro_pitch_rate(rate, seq, valid=flags[0], sensor_fault=flags[1], over_range=flags[2])
        assert len(data) == 8 and data[7] == reference_frame_crc(0x100, data)
        sample = icd.decode_gyro_pitch_rate(data)
        assert abs(sample.pitch_rate_rad_s - rate) <= 0.5e-6 + 1e-12
        assert (sample.seq, sample.valid, sample.sensor_fault, sample.over_range) == (seq, *flags)


@pytest.mark.parametrize("encode, frame_id", [(icd.encode_fin_cmd, 0x101), (icd.encode_fin_pos, 0x102)])
def test_fin_round_trip_rounds_to_quantum(rng, encode, frame_id):
    for _ in range(N_RANDOM):
        fins = tuple(rng.uniform(-0.2047, 0.2047) for _ in range(4))
        seq = rng.randrange(256)
        data = encode(fins, seq)
        assert data[7] == reference_frame_crc(frame_id, data)
        frame = icd.decode_fin_frame(data)
        assert frame.seq == seq
        for sent, got in zip(fins, frame.fins_rad):
            assert got == round(sent / 1e-4) * 1e-4
            assert abs(got - sent) <= 0.5e-4 + 1e-12


def test_fin_pure_pitch_pattern_survives():
    d = 0.0371
    frame = icd.decode_fin_frame(icd.encode_fin_cmd((d, d, -d, -d), 7))
    assert frame.fins_rad == (d, d, -d, -d)


def test_node_status_round_trip(rng):
    for _ in range(500):
        node = rng.choice(list(link.NodeId))
        uptime = rng.randrange(2**32)
        state = rng.choice(list(link.NodeState))
        seq = rng.randrange(256)
        data = icd.encode_node_status(node, uptime, state, seq)
        frame_id = cf.node_status_id(node)
        assert data[7] == reference_frame_crc(frame_id, data)
        assert icd.decode_node_status(frame_id, data) == link.NodeStatus(node, uptime, state, seq)


def test_decoders_refuse_wrong_length_and_id():
    with pytest.raises(ValueError, match="8 bytes"):
        icd.decode_gyro_pitch_rate(bytes(7))
    with pytest.raises(ValueError, match="8 bytes"):
        icd.decode_fin_frame(bytes(9))
    with pytest.raises(ValueError, match="not a NODE_STATUS"):
        icd.decode_node_status(0x100, bytes(8))


# --- the compiled fast path equals cantools ------------------------------------------
def _with_reference_crc(frame_id: int, data: bytes) -> bytes:
    return bytes(data[:7]) + bytes((reference_frame_crc(frame_id, data),))


def test_fast_encode_equals_cantools(db, rng):
    for _ in range(N_RANDOM):
        rate = rng.uniform(-2147.0, 2147.0)
        seq = rng.randrange(256)
        flags = [rng.randrange(2) for _ in range(3)]
        expected = db.encode_message(
            0x100,
            {
                "pitch_rate": rate,
                "seq": seq,
                "status_valid": flags[0],
                "status_sensor_fault": flags[1],
                "status_over_range": flags[2],
                "crc": 0,
            },
        )
        got = icd.encode_gyro_pitch_rate(rate, seq, valid=flags[0], sensor_fault=flags[1], over_range=flags[2])
        assert got == _with_reference_crc(0x100, expected)

        fins = [rng.uniform(-0.2047, 0.2047) for _ in range(4)]
        signals = {f"fin{i + 1}": v for i, v in enumerate(fins)} | {"seq": seq, "crc": 0}
        for frame_id, encode in ((0x101, icd.encode_fin_cmd), (0x102, icd.encode_fin_pos)):
            expected = db.encode_message(frame_id, signals)
            assert encode(fins, seq) == _with_reference_crc(frame_id, expected)

        node = rng.choice(list(link.NodeId))
        uptime, state = rng.randrange(2**32), rng.randrange(4)
        frame_id = 0x700 + node
        expected = db.encode_message(frame_id, {"uptime": uptime, "state": state, "seq": seq, "crc": 0})
        assert icd.encode_node_status(node, uptime, state, seq) == _with_reference_crc(frame_id, expected)


def test_fast_decode_equals_cantools(db, rng):
    for _ in range(N_RANDOM):
        data = bytes(rng.randrange(256) for _ in range(8))
        ref = db.decode_message(0x100, data, decode_choices=False)
        sample = icd.decode_gyro_pitch_rate(data)
        assert sample.pitch_rate_rad_s == ref["pitch_rate"]
        assert sample.seq == ref["seq"]
        assert (sample.valid, sample.sensor_fault, sample.over_range) == (
            bool(ref["status_valid"]),
            bool(ref["status_sensor_fault"]),
            bool(ref["status_over_range"]),
        )
        for frame_id in (0x101, 0x102):
            ref = db.decode_message(frame_id, data, decode_choices=False)
            frame = icd.decode_fin_frame(data)
            assert frame.fins_rad == tuple(ref[f"fin{i + 1}"] for i in range(4))
            assert frame.seq == ref["seq"]
        node_data = data[:4] + bytes((rng.randrange(4),)) + data[5:]
        for frame_id in (0x701, 0x702, 0x703):
            ref = db.decode_message(frame_id, node_data, decode_choices=False)
            status = icd.decode_node_status(frame_id, node_data)
            assert (status.uptime_s, int(status.state), status.seq) == (ref["uptime"], ref["state"], ref["seq"])


def test_fast_path_follows_the_dbc(tmp_path, rng):
    # The codec is compiled from the DBC, not hard-wired: double the fin scale in a copy.
    text = cf.DBC_PATH.read_text().replace("(0.0001,0) [-0.2047|0.2047]", "(0.0002,0) [-0.4094|0.4094]")
    path = tmp_path / "coarse_fins.dbc"
    path.write_text(text)
    codec = cf.load_codec(path)
    assert codec.fin_encoding_limit_rad == 0.4094 and codec.fin_quantum_rad == 2e-4
    for _ in range(200):
        fins = [rng.uniform(-0.4094, 0.4094) for _ in range(4)]
        signals = {f"fin{i + 1}": v for i, v in enumerate(fins)} | {"seq": 3, "crc": 0}
        expected = codec.database.encode_message(0x101, signals)
        data = codec.encode_fin_cmd(fins, 3)
        assert data == _with_reference_crc(0x101, expected)
        assert codec.decode_fin_frame(data).fins_rad == tuple(
            codec.database.decode_message(0x101, data)[f"fin{i + 1}"] for i in range(4)
        )


def test_codec_refuses_a_dbc_it_cannot_compile(tmp_path):
    # Only fin2 of FIN_CMD changed: the four fins no longer share one layout.
    text = cf.DBC_PATH.read_text().replace(
        'SG_ fin2 : 12|12@1- (0.0001,0) [-0.2047|0.2047] "rad" FIN_SERVOS',
        'SG_ fin2 : 12|12@1- (0.0002,0) [-0.4094|0.4094] "rad" FIN_SERVOS',
    )
    path = tmp_path / "changed.dbc"
    path.write_text(text)
    with pytest.raises(ValueError, match="FIN_POS must have the same layout|share one length"):
        cf.load_codec(path)
    with pytest.raises(FileNotFoundError, match="DBC file"):
        cf.load_codec(tmp_path / "missing.dbc")


# --- encode refuses what it cannot represent -----------------------------------------
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 0.2048, -0.2048, 1.0])
@pytest.mark.parametrize("position", range(4))
def test_fin_encode_refuses_nan_inf_out_of_range(bad, position):
    fins = [0.01, -0.01, 0.02, -0.02]
    fins[position] = bad
    with pytest.raises(ValueError, match=f"fin{position + 1}"):
        icd.encode_fin_cmd(fins, 0)
    with pytest.raises(ValueError, match=f"fin{position + 1}"):
        icd.encode_fin_pos(fins, 0)


def test_fin_encode_configured_limit_refuses_without_clamping():
    assert icd.decode_fin_frame(icd.encode_fin_cmd((0.05, -0.05, 0.05, -0.05), 1, fin_limit_rad=0.05)).fins_rad == (
        0.05,
        -0.05,
        0.05,
        -0.05,
    )
    with pytest.raises(ValueError, match="send neutral"):
        icd.encode_fin_cmd((0.0, 0.0500001, 0.0, 0.0), 1, fin_limit_rad=0.05)
    with pytest.raises(ValueError, match="fin_limit_rad"):
        icd.encode_fin_cmd((0.0, 0.0, 0.0, 0.0), 1, fin_limit_rad=0.3)


@pytest.mark.parametrize(
    "call, exc, match",
    [
        (lambda: icd.encode_fin_cmd((0.0, 0.0, 0.0), 0), ValueError, "4 fin values"),
        (lambda: icd.encode_fin_cmd((0.0,) * 4, 256), ValueError, "uint8"),
        (lambda: icd.encode_fin_cmd((0.0,) * 4, -1), ValueError, "uint8"),
        (lambda: icd.encode_fin_cmd((0.0,) * 4, 1.0), TypeError, None),
        (lambda: icd.encode_gyro_pitch_rate(math.nan, 0), ValueError, "pitch_rate_rad_s"),
        (lambda: icd.encode_gyro_pitch_rate(math.inf, 0), ValueError, "pitch_rate_rad_s"),
        (lambda: icd.encode_gyro_pitch_rate(2148.0, 0), ValueError, "pitch_rate_rad_s"),
        (lambda: icd.encode_node_status(1, 10, 4, 0), ValueError, "NodeState"),
        (lambda: icd.encode_node_status(5, 10, 1, 0), ValueError, "not an ICD node"),
        (lambda: icd.encode_node_status(1, -1, 1, 0), ValueError, "uptime_s"),
        (lambda: icd.encode_node_status(1, 2**32, 1, 0), ValueError, "uptime_s"),
        (lambda: icd.encode_node_status(1, 1.5, 1, 0), TypeError, None),
    ],
)
def test_encode_refuses_bad_input(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


# --- FrameReceiver ---------------------------------------------------------------
def _with_valid_crc(frame_id: int, data: bytes) -> bytes:
    return bytes(data[:7]) + bytes((can_crc.frame_crc(frame_id, data),))


def _expect(counters: dict[str, int], **nonzero: int) -> None:
    expected = dict.fromkeys(counters, 0) | nonzero
    assert counters == expected


def test_receiver_accepts_and_counts_each_rejection_kind():
    rx = can_receiver.FrameReceiver([cf.GYRO_PITCH_RATE_ID, cf.FIN_POS_ID, 0x702])
    good = icd.encode_gyro_pitch_rate(0.5, 10)
    assert rx.accept(0x100, good) == link.GyroSample(0.5, 10, True, False, False)

    assert rx.accept(0x123, good) is None  # unknown id
    assert rx.accept(0x101, icd.encode_fin_cmd((0.0,) * 4, 0)) is None  # ICD id, not handled here
    assert rx.accept(0x100, good, is_extended_id=True) is None  # 29-bit frame
    assert rx.accept(0x100, good[:7]) is None  # dlc 7
    assert rx.accept(0x100, good + b"\x00") is None  # dlc 9
    corrupted = bytearray(icd.encode_gyro_pitch_rate(0.5, 11))
    corrupted[2] ^= 0x10
    assert rx.accept(0x100, corrupted) is None  # crc
    assert rx.accept(0x100, icd.encode_gyro_pitch_rate(0.7, 10)) is None  # counter did not advance
    assert rx.accept(0x100, icd.encode_gyro_pitch_rate(25.0, 11)) is None  # |rate| > 20 rad/s
    _expect(rx.counters(), accepted=1, unknown_id=3, length=2, crc=1, stale_counter=1, range=1)

    # Only accepted frames advance the counter: seq 11 was dropped, 12 is a gap of one.
    assert rx.accept(0x100, icd.encode_gyro_pitch_rate(-0.5, 12)).seq == 12
    _expect(rx.counters(), accepted=2, unknown_id=3, length=2, crc=1, stale_counter=1, range=1, seq_gap=1,
            frames_lost=1)


def test_receiver_range_checks_fins_and_node_state():
    rx = can_receiver.FrameReceiver([cf.FIN_POS_ID, 0x702], fin_limit_rad=0.06)
    assert rx.accept(0x102, icd.encode_fin_pos((0.06, -0.06, 0.0, 0.0), 1)) is not None
    assert rx.accept(0x102, icd.encode_fin_pos((0.0, 0.0, 0.0601, 0.0), 2)) is None
    # The gyro limit is inclusive in the same way.
    rx_gyro = can_receiver.FrameReceiver([cf.GYRO_PITCH_RATE_ID], max_pitch_rate_rad_s=3.0)
    assert rx_gyro.accept(0x100, icd.encode_gyro_pitch_rate(-3.0, 1)) is not None
    assert rx_gyro.accept(0x100, icd.encode_gyro_pitch_rate(3.000001, 2)) is None
    # raw -2048 (-0.2048 rad) is the one value the 12-bit field holds beyond the DBC range.
    rx_default = can_receiver.FrameReceiver([cf.FIN_POS_ID])
    raw_min = _with_valid_crc(0x102, (0x800).to_bytes(7, "little") + b"\x00")
    assert icd.decode_fin_frame(raw_min).fins_rad[0] == -0.2048
    assert rx_default.accept(0x102, raw_min) is None
    _expect(rx_default.counters(), range=1)
    bad_state = _with_valid_crc(0x702, (100).to_bytes(4, "little") + bytes((7, 1, 0, 0)))
    assert rx.accept(0x702, bad_state) is None
    good_state = icd.encode_node_status(link.NodeId.GYRO, 100, link.NodeState.DEGRADED, 1)
    assert rx.accept(0x702, good_state) == link.NodeStatus(link.NodeId.GYRO, 100, link.NodeState.DEGRADED, 1)
    _expect(rx.counters(), accepted=2, range=2)


def test_receiver_counters_are_per_id_and_wrap():
    rx = can_receiver.FrameReceiver([cf.GYRO_PITCH_RATE_ID, cf.FIN_CMD_ID])
    for seq in (254, 255, 0, 1):
        assert rx.accept(0x100, icd.encode_gyro_pitch_rate(0.0, seq)) is not None
    # Same seq on another id is not stale (nor would it be on FIN_CMD, an echo).
    assert rx.accept(0x101, icd.encode_fin_cmd((0.0,) * 4, 1)) is not None
    assert rx.last_seq(0x100) == 1 and rx.last_seq(0x101) == 1
    # 1 -> 200 loses 198 samples; 200 -> 3 across the wrap loses 58.
    assert rx.accept(0x100, icd.encode_gyro_pitch_rate(0.0, 200)) is not None
    assert rx.accept(0x100, icd.encode_gyro_pitch_rate(0.0, 3)) is not None
    _expect(rx.counters(), accepted=7, seq_gap=2, frames_lost=198 + 58)


def test_echo_seq_frames_may_repeat_their_seq():
    """FIN_CMD/FIN_POS seq echoes the sample/command: a repeat is the failsafe's neutral command."""
    rx = can_receiver.FrameReceiver([cf.FIN_CMD_ID, cf.FIN_POS_ID, cf.GYRO_PITCH_RATE_ID])
    assert rx.accept(0x101, icd.encode_fin_cmd((0.03, 0.03, -0.03, -0.03), 7)) is not None
    neutral = rx.accept(0x101, icd.encode_fin_cmd((0.0,) * 4, 7))
    assert neutral is not None and neutral.fins_rad == (0.0,) * 4
    assert rx.accept(0x102, icd.encode_fin_pos((0.0,) * 4, 7)) is not None
    assert rx.accept(0x102, icd.encode_fin_pos((0.0,) * 4, 7)) is not None
    assert rx.accept(0x101, icd.encode_fin_cmd((0.0,) * 4, 30)) is not None  # no gap either
    # the gyro's seq is a real alive counter
    assert rx.accept(0x100, icd.encode_gyro_pitch_rate(0.1, 7)) is not None
    assert rx.accept(0x100, icd.encode_gyro_pitch_rate(0.1, 7)) is None
    _expect(rx.counters(), accepted=6, stale_counter=1)


def test_receiver_counters_dict_is_a_copy():
    rx = can_receiver.FrameReceiver([cf.GYRO_PITCH_RATE_ID])
    snapshot = rx.counters()
    snapshot["crc"] = 99
    assert rx.counters()["crc"] == 0
    assert set(snapshot) == {"accepted", *can_receiver.REJECTION_KINDS, "seq_gap", "frames_lost"}


def test_receiver_refuses_bad_configuration():
    with pytest.raises(ValueError, match="not in the ICD"):
        can_receiver.FrameReceiver([0x555])
    with pytest.raises(ValueError, match="max_pitch_rate_rad_s"):
        can_receiver.FrameReceiver([0x100], max_pitch_rate_rad_s=math.nan)
    with pytest.raises(ValueError, match="fin_limit_rad"):
        can_receiver.FrameReceiver([0x101], fin_limit_rad=-1.0)


def test_receiver_rejects_every_single_bit_flip():
    # CRC-8 detects all single-bit errors in the 7 covered bytes and in the CRC byte.
    rx = can_receiver.FrameReceiver([cf.FIN_CMD_ID])
    good = icd.encode_fin_cmd((0.01, 0.01, -0.01, -0.01), 5)
    for bit in range(64):
        flipped = bytearray(good)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert rx.accept(0x101, flipped) is None
    _expect(rx.counters(), crc=64)
