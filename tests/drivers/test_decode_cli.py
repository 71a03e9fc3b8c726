"""``phenorig decode``: JSON records and the summary line, on real and damaged captures."""

from __future__ import annotations

import argparse
import json

import pytest
from drivers_testutil import VN100_LOG

from phenorig.commands import decode
from phenorig.drivers.canimu import load_dbc
from phenorig.drivers.errors import DriverError
from phenorig.drivers.fakes.canimu import synthetic_can_messages, write_can_log
from phenorig.drivers.fakes.totalstation import encode_epoch
from phenorig.drivers.transports import write_transcript
from phenorig.drivers.zaber import encode_reply


def _run(capsys, *argv):
    # the verb's own parser: building the whole CLI would import every other verb's stack
    parser = argparse.ArgumentParser(prog="phenorig decode")
    decode.add_arguments(parser)
    rc = decode.run(parser.parse_args(list(argv)))
    out = capsys.readouterr()
    return rc, out.out.splitlines(), out.err


@pytest.mark.skipif(not VN100_LOG.is_file(), reason="real VN-100 capture absent (../shared not mounted)")
def test_decode_real_vn100_capture_json(capsys):
    rc, lines, _ = _run(capsys, "vectornav", str(VN100_LOG), "--json")
    assert rc == 0
    recs = [json.loads(x) for x in lines]
    assert recs[-1] == {"type": "summary", "records": 975, "checksum_errors": 0, "parse_errors": 0,
                        "bytes_skipped": 0, "bytes": VN100_LOG.stat().st_size}
    assert len(recs) == 976 and recs[0]["ypr_deg"] == [170.786, -5.153, 9.88] and recs[0]["quat"] == [None] * 4


def test_decode_damaged_nmea_transcript_reports_errors(tmp_path, capsys):
    good = encode_epoch(0.0, ("PJK", "GGA"))
    bad = bytearray(encode_epoch(0.05))
    bad[20] ^= 0x01  # flips a digit: checksum error
    p = write_transcript(tmp_path / "ts.phtr", [(1, b"\xff\xfe" + good[:30]), (2, good[30:]), (3, bytes(bad))])
    rc, lines, _ = _run(capsys, "nmea-ts", str(p), "--json")
    recs = [json.loads(x) for x in lines]
    summary = recs[-1]
    assert rc == 0 and summary["records"] == 2 and summary["checksum_errors"] == 1 and summary["bytes_skipped"] > 2
    assert any(r["type"] == "error" and r["error"] == "ChecksumError" for r in recs)
    assert recs[0]["type"] == "PJK" and recs[0]["t_host_ns"] == 2  # the recorded time of its last chunk


def test_decode_human_output_and_zaber(tmp_path, capsys):
    p = tmp_path / "z.bin"
    p.write_bytes(encode_reply(1, 1, data="42", msg_id=3) + b"garbage\r\n" + encode_reply(1, 1, reply="RJ", data="BADDATA"))
    rc, lines, _ = _run(capsys, "zaber", str(p))
    assert rc == 0 and len(lines) == 3 and lines[0].startswith("reply:") and "data=42" in lines[0]
    assert lines[-1] == "summary: 2 records, 0 checksum errors, 0 other bad frames, 9 bytes skipped of 59"


def test_decode_can_log(tmp_path, capsys):
    p = write_can_log(tmp_path / "imu.log", synthetic_can_messages(load_dbc(), 20))
    rc, lines, _ = _run(capsys, "canimu", str(p), "--json", "--limit", "3")
    assert rc == 0 and len(lines) == 4 and json.loads(lines[-1])["records"] == 20


def test_decode_missing_file_is_a_typed_error(capsys):
    # the CLI prints DriverErrors as one "error: ..." line (phenorig/cli.py)
    with pytest.raises(DriverError, match="cannot read transcript /nonexistent/capture.bin"):
        _run(capsys, "grbl", "/nonexistent/capture.bin")


def test_decode_is_a_registered_verb():
    assert decode.NAME == "decode" and "checksum" in decode.HELP
