"""Protocol-speaking fakes for the far end of a link, and byte encoders for transcripts.

Fakes (each runs in a thread on the master end of a pty, or on a python-can virtual bus):
:class:`FakeZaber`, :class:`FakeGrbl`, :class:`FakeVectorNav`, :class:`FakeTotalStation`,
:class:`FakeCanIMU`. They replace the device, never the driver: ``fake+<driver>://`` URLs run the
real driver against them; the simulator and the daemon's tests use them directly.

Encoders (what the simulator writes into transcripts with
:class:`~phenorig.drivers.transports.TranscriptWriter`): ``encode_vnymr``, ``encode_vnqmr``,
``encode_vnimu``, ``encode_vn_binary``, ``encode_pjk``, ``encode_ggk``, ``encode_gga``,
``encode_zaber_reply``, ``encode_grbl_status``, ``encode_can_sample`` / ``write_can_log``, and the
synthetic-motion helpers ``encode_sample`` (VN-100) and ``encode_epoch`` (total station).
"""

from phenorig.drivers.fakes.canimu import FakeCanIMU, encode_can_sample, synthetic_can_messages, write_can_log
from phenorig.drivers.fakes.grbl import FakeGrbl
from phenorig.drivers.fakes.totalstation import FakeTotalStation, encode_epoch, prism_state
from phenorig.drivers.fakes.vectornav import FakeVectorNav, encode_sample, synthetic_state
from phenorig.drivers.fakes.zaber import FakeZaber
from phenorig.drivers.grbl import encode_banner as encode_grbl_banner
from phenorig.drivers.grbl import encode_line as encode_grbl_line
from phenorig.drivers.grbl import encode_status as encode_grbl_status
from phenorig.drivers.nmea import encode_gga, encode_ggk, encode_pjk
from phenorig.drivers.vectornav import encode_binary as encode_vn_binary
from phenorig.drivers.vectornav import encode_command as encode_vn_command
from phenorig.drivers.vectornav import encode_vnerr, encode_vnimu, encode_vnqmr, encode_vnymr
from phenorig.drivers.zaber import encode_alert as encode_zaber_alert
from phenorig.drivers.zaber import encode_command as encode_zaber_command
from phenorig.drivers.zaber import encode_info as encode_zaber_info
from phenorig.drivers.zaber import encode_reply as encode_zaber_reply

__all__ = [
    "FakeCanIMU", "FakeGrbl", "FakeTotalStation", "FakeVectorNav", "FakeZaber",
    "encode_can_sample", "encode_epoch", "encode_gga", "encode_ggk", "encode_grbl_banner", "encode_grbl_line",
    "encode_grbl_status", "encode_pjk", "encode_sample", "encode_vn_binary", "encode_vn_command", "encode_vnerr",
    "encode_vnimu", "encode_vnqmr", "encode_vnymr", "encode_zaber_alert", "encode_zaber_command", "encode_zaber_info",
    "encode_zaber_reply", "prism_state", "synthetic_can_messages", "synthetic_state", "write_can_log",
]
