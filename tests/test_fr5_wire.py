"""FR5 wire formats: CNDE frames and offsets, the legacy packet checksum, 8080 frames, error table."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from rog_cell.drivers.fr5.cnde import (
    CndeLayout,
    FrameDecoder,
    FrameType,
    decode_output_config,
    encode_frame,
    encode_output_config,
)
from rog_cell.drivers.fr5.errors import Fr5ControllerError, Fr5FaultedError, error_meaning, raise_for_code
from rog_cell.drivers.fr5.legacy import DATA_LEN, FRAME_SIZE, OFFSETS, PacketDecoder, checksum, encode_packet
from rog_cell.drivers.fr5.text import encode_text_frame, parse_text_frame


class TestCndeLayoutMatchesTheReference:
    def test_default_prefix_offsets(self) -> None:
        names = [
            "program_state", "robot_state", "main_code", "sub_code", "robot_mode", "actual_joint_pos",
            "actual_TCP_pos", "actual_flange_pos", "actual_joint_vel", "actual_joint_acc",
            "target_TCP_cmpvel", "target_TCP_vel", "actual_TCP_cmpvel", "actual_TCP_vel",
            "actual_joint_torque", "tool_id", "wobj_id",
        ]  # fmt: skip
        layout = CndeLayout(names)
        expected = {"program_state": 0, "robot_state": 1, "main_code": 2, "sub_code": 6, "robot_mode": 10,
                    "actual_joint_pos": 11, "actual_TCP_pos": 59, "actual_flange_pos": 107,
                    "actual_joint_vel": 155, "actual_joint_acc": 203, "target_TCP_cmpvel": 251,
                    "target_TCP_vel": 267, "actual_TCP_cmpvel": 315, "actual_TCP_vel": 331,
                    "actual_joint_torque": 379, "tool_id": 427, "wobj_id": 431}  # fmt: skip
        assert layout.offsets == expected
        assert layout.size == 435

    def test_round_trip_and_raw_bytes(self) -> None:
        layout = CndeLayout(["main_code", "actual_joint_pos", "motion_done"])
        data = layout.encode(
            {"main_code": [7], "actual_joint_pos": [1, 2, 3, 4, 5, -90.5], "motion_done": [1]}
        )
        assert struct.unpack_from("<i", data, 0)[0] == 7
        assert struct.unpack_from("<d", data, 4 + 5 * 8)[0] == -90.5
        assert layout.decode(data)["actual_joint_pos"] == (1.0, 2.0, 3.0, 4.0, 5.0, -90.5)
        with pytest.raises(ValueError):
            layout.decode(data[:-1])

    def test_unknown_name_is_refused(self) -> None:
        with pytest.raises(KeyError):
            CndeLayout(["no_such_state"])

    def test_output_config_round_trip(self) -> None:
        period, names = decode_output_config(encode_output_config(20, ["a", "b_c"]))
        assert (period, names) == (20, ["a", "b_c"])


class TestCndeFramesAreReassembled:
    def _frames(self, n: int) -> list[bytes]:
        return [encode_frame(FrameType.OUTPUT_DATA, bytes([i]) * (10 + i), i) for i in range(n)]

    def test_frame_bytes(self) -> None:
        raw = encode_frame(FrameType.MESSAGE, b"\x00", 5)
        assert raw == b"\x5a\x5a\x05\x06\x01\x00\x00\xa5\xa5"

    def test_split_merged_and_garbage(self) -> None:
        frames = self._frames(4)
        stream = b"\x01\x02" + frames[0] + frames[1] + frames[2][:3]
        dec = FrameDecoder()
        got = dec.feed(stream)
        assert [f.count for f in got] == [0, 1]
        got = dec.feed(frames[2][3:] + frames[3][:9])
        assert [f.count for f in got] == [2]
        got = dec.feed(frames[3][9:])
        assert [(f.count, f.data) for f in got] == [(3, bytes([3]) * 13)]
        assert dec.dropped_bytes == 2

    def test_byte_by_byte(self) -> None:
        dec = FrameDecoder()
        out = []
        for b in b"".join(self._frames(3)):
            out += dec.feed(bytes([b]))
        assert [f.count for f in out] == [0, 1, 2]

    def test_bad_tail_resyncs(self) -> None:
        bad = bytearray(self._frames(1)[0])
        bad[-1] = 0
        good = self._frames(2)[1]
        got = FrameDecoder().feed(bytes(bad) + good)
        assert [f.count for f in got] == [1]


class TestLegacyChecksum:
    def test_checksum_is_byte_sum_mod_65536(self) -> None:
        assert checksum(b"\xff" * 300) == (255 * 300) % 65536
        raw = encode_packet({"jt_cur_pos": [170.0, -170.0, 150.0, 10.0, 20.0, 30.0]}, 9)
        assert len(raw) == FRAME_SIZE and struct.unpack_from("<H", raw, 3)[0] == DATA_LEN
        assert struct.unpack_from("<H", raw, FRAME_SIZE - 2)[0] == sum(raw[:-2]) % 65536

    def test_frames_summing_past_65536_are_accepted(self) -> None:
        # The vendor Python reader compares the unbounded sum and rejects exactly these frames.
        body = bytearray(b"\x5a\x5a\x07") + struct.pack("<H", DATA_LEN) + b"\x77" * DATA_LEN
        struct.pack_into("<6d", body, 16, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
        assert sum(body) > 65536
        frame = bytes(body) + struct.pack("<H", sum(body) % 65536)
        got = PacketDecoder().feed(frame)
        assert len(got) == 1 and got[0].fields["jt_cur_pos"] == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)

    def test_named_offsets(self) -> None:
        raw = encode_packet({"jt_cur_pos": [1, 2, 3, 4, 5, 6], "rbt_enable_state": [1], "main_code": [3]}, 0)
        assert struct.unpack_from("<6d", raw, 16) == (1, 2, 3, 4, 5, 6)
        assert struct.unpack_from("<i", raw, 771)[0] == 1
        assert struct.unpack_from("<i", raw, 7)[0] == 3
        assert OFFSETS["motion_done"][0] == 550

    def test_bad_checksum_dropped_not_zero_filled(self) -> None:
        good = encode_packet({"jt_cur_pos": [10, 20, 30, 40, 50, 60]}, 1)
        bad = bytearray(encode_packet({"jt_cur_pos": [11, 21, 31, 41, 51, 61]}, 2))
        bad[-1] ^= 0x5A
        dec = PacketDecoder()
        got = dec.feed(bytes(bad) + good[:100])
        got += dec.feed(good[100:])
        assert [p.counter for p in got] == [1]
        assert got[0].fields["jt_cur_pos"] == (10, 20, 30, 40, 50, 60)
        assert dec.bad_checksums == 1


class TestTextFrames:
    def test_round_trip(self) -> None:
        raw = encode_text_frame(3, 103, "PAUSE")
        assert raw == b"/f/bIII3III103III5IIIPAUSEIII/b/f"
        frame = parse_text_frame(raw.decode())
        assert (frame.count, frame.cmd_id, frame.content) == (3, 103, "PAUSE")

    @pytest.mark.parametrize(
        "bad", ["/f/bIII1III2III/b/f", "/f/bIII1III2III9IIIxIII/b/f", "xIII1III2III1IIIaIII/b/f"]
    )
    def test_malformed(self, bad: str) -> None:
        with pytest.raises(ValueError):
            parse_text_frame(bad)


class TestErrorTable:
    def test_vendor_meanings(self) -> None:
        assert error_meaning(112) == "target pose unreachable"
        assert error_meaning(-506).startswith("method not defined")
        assert error_meaning(12345) == "unknown error"

    def test_raise_for_code(self) -> None:
        raise_for_code("MoveJ", 0)
        with pytest.raises(Fr5ControllerError) as info:
            raise_for_code("MoveJ", 101)
        assert info.value.code == 101 and "not enabled" in str(info.value)
        with pytest.raises(Fr5FaultedError):
            raise_for_code("GetActualTCPPose", 14, getter=True)
        assert not np.isnan(float(info.value.code))
