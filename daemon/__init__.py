"""phenorig.daemon — acquisition: config, supervision, sessions, recorder, control socket, systemd.

Modules: :mod:`~phenorig.daemon.config` (layered frozen config), :mod:`~phenorig.daemon.supervisor`
(one reader per device, health, reconnect), :mod:`~phenorig.daemon.recorder` (bounded queues and
writer threads into the store), :mod:`~phenorig.daemon.session` (turntable step-and-shoot and
continuous sessions), :mod:`~phenorig.daemon.timebase` (clock correlation and device clock fits),
:mod:`~phenorig.daemon.control` (Unix socket), :mod:`~phenorig.daemon.notify` (sd_notify),
:mod:`~phenorig.daemon.disk`, :mod:`~phenorig.daemon.scan` and :mod:`~phenorig.daemon.service`
(the daemon's main loop). See docs/daemon.md.
"""
