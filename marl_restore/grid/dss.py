"""OpenDSS contexts kept from moving the process's working directory, and the series elements of a
compiled circuit: what the grid layer and the offline case tool share."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import opendssdirect

_CWD_LOCK = threading.Lock()  # OpenDSS moves the process-wide cwd (compile, and a new context's data path)


def new_context():
    """A fresh OpenDSS context, keeping the process's cwd (a new context changes to its data path)."""
    with _CWD_LOCK:
        cwd = os.getcwd()
        try:
            return opendssdirect.NewContext()
        finally:
            os.chdir(cwd)


def compile_master(dss, master: Path) -> None:
    """``compile`` a master file in ``dss`` (an OpenDSS context), keeping the process's cwd."""
    with _CWD_LOCK:
        cwd = os.getcwd()
        try:
            dss.Text.Command(f'compile "{master}"')
        finally:
            os.chdir(cwd)


def series_elements(dss):
    """Every enabled series power-delivery element of ``dss`` (lines, transformers, reactors between
    buses) as (name, terminal buses, whether a terminal is open); the element stays active for the
    caller to read more of it."""
    for name in dss.PDElements.AllNames():
        dss.Circuit.SetActiveElement(name)
        if dss.PDElements.IsShunt() or not dss.CktElement.Enabled():
            continue
        buses = [b.split(".")[0].lower() for b in dss.CktElement.BusNames()]
        if len(buses) >= 2:
            yield name.lower(), buses, any(dss.CktElement.IsOpen(t + 1, 0) for t in range(len(buses)))
