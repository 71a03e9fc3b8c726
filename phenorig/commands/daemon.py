"""``phenorig daemon``: the long-running acquisition service (run by systemd, see docs/daemon.md)."""

from __future__ import annotations

import argparse

from phenorig.daemon.config import DEFAULT_CONFIG_PATH, parse_device_args

NAME = "daemon"
HELP = "run the acquisition daemon: supervised devices, sessions on request, control socket, systemd notify"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help=f"TOML config file (systemd passes {DEFAULT_CONFIG_PATH})")
    parser.add_argument("--socket", default=None, help="control socket path (overrides daemon.socket)")
    parser.add_argument("--data-root", default=None, help="where sessions are written (overrides daemon.data_root)")
    parser.add_argument("--device", action="append", metavar="NAME=URL", help="add or replace a device (repeatable)")


def overrides_from(args: argparse.Namespace) -> dict:
    over: dict = {}
    if args.socket:
        over.setdefault("daemon", {})["socket"] = args.socket
    if args.data_root:
        over.setdefault("daemon", {})["data_root"] = args.data_root
    devices = parse_device_args(args.device)
    if devices:
        over["devices"] = devices
    return over


def run(args: argparse.Namespace) -> int:
    from phenorig.daemon.service import Daemon

    return Daemon(args.config, overrides=overrides_from(args)).run()
