"""Driver tests: prints how many hypothesis examples each property test ran.

Each property test counts its examples (drivers_testutil.count_example); the counts appear in a
terminal summary section. Point the device tests at a bench device with
``PHENORIG_HW_ZABER=zaber:///dev/ttyUSB0`` (``VECTORNAV``, ``GRBL``, ``NMEA_TS``) -- marked hardware.
"""

from __future__ import annotations

from drivers_testutil import EXAMPLES


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ARG001
    if not EXAMPLES:
        return
    terminalreporter.section("hypothesis examples run (drivers)")
    for name, n in sorted(EXAMPLES.items()):
        terminalreporter.write_line(f"{name}: {n} examples")
    terminalreporter.write_line(f"total: {sum(EXAMPLES.values())} examples")
