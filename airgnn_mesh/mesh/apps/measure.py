"""What the bench reads off the mesh's processes: peak resident memory and CPU time (psutil, /proc).

* Peak resident memory: Linux's high-water mark ``VmHWM`` of ``/proc/<pid>/status``, the
  largest resident set the process ever had (not a sample that may miss a short peak). The
  driver (the bench's own process) resets its mark at the start of each mesh size
  (``/proc/self/clear_refs``, "5"), so its figure is that size's peak. Where /proc is not
  there, the current RSS (psutil) stands in, and ``exact`` says so.
* CPU: user + system seconds of a process (psutil), read before and after a block of work.
* Which process is which: the launcher's names (``emulator`` or ``emulator-<s>``; ``node-<i>``
  or ``nodes-<a>-<b>`` for a host of several nodes; ``weights``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import psutil


def reset_own_peak() -> bool:
    """Reset this process's peak-RSS mark (Linux); False where that is not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_rss_mb(pid: int) -> tuple[float, bool]:
    """(peak resident MiB of process ``pid``, exact): VmHWM where /proc has it, else its RSS now."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0, True
    except OSError:
        pass
    try:
        return psutil.Process(pid).memory_info().rss / 2**20, False
    except psutil.NoSuchProcess:
        return float("nan"), False


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (NaN once it is gone)."""
    try:
        t = psutil.Process(pid).cpu_times()
        return float(t.user + t.system)
    except psutil.NoSuchProcess:
        return float("nan")


def role_of(name: str) -> str:
    """``emulators`` | ``nodes`` | ``weights`` | ``other`` for a launcher process name."""
    if name.startswith("emulator"):
        return "emulators"
    if name.startswith("node"):
        return "nodes"
    return "weights" if name == "weights" else "other"


def mesh_peaks(procs: Mapping[str, Any]) -> dict:
    """Peak resident MiB of a mesh's processes (name -> Popen): per emulator process, the sum
    over node processes, the largest node process, the weights service; ``exact``: all VmHWM."""
    out: dict = {"emulators": {}, "nodes": 0.0, "node_process_max": 0.0, "weights": 0.0, "exact": True}
    for name, proc in procs.items():
        mb, exact = peak_rss_mb(proc.pid)
        out["exact"] = out["exact"] and exact
        role = role_of(name)
        if role == "emulators":
            out["emulators"][name] = mb
        elif role == "nodes":
            out["nodes"] += mb
            out["node_process_max"] = max(out["node_process_max"], mb)
        elif role == "weights":
            out["weights"] = mb
    return out


def driver_peak_mb() -> tuple[float, bool]:
    """This process's peak resident MiB since :func:`reset_own_peak` (or since it started)."""
    return peak_rss_mb(os.getpid())


def emulator_cpu(procs: Mapping[str, Any]) -> dict[str, float]:
    """CPU seconds so far of each emulator process, by name."""
    return {name: cpu_seconds(p.pid) for name, p in procs.items() if role_of(name) == "emulators"}


def node_cpu_total(procs: Mapping[str, Any]) -> float:
    """CPU seconds so far of all node processes together (those gone count as 0)."""
    total = 0.0
    for name, p in procs.items():
        if role_of(name) == "nodes":
            s = cpu_seconds(p.pid)
            total += 0.0 if s != s else s  # NaN: gone
    return total
