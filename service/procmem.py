"""Resident memory of a process tree from ``/proc`` (Linux): what the soak (service/soak.py) samples."""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path


def tree_memory_kib(pid: int, min_age_s: float = 2.0) -> dict[int, tuple[int, int]]:
    """(VmRSS, RssAnon) in KiB of ``pid`` and of its descendants, by pid: resident memory, and the part
    of it that is not file pages (what a leak grows; mapped libraries come and go under the page cache).
    Descendants younger than ``min_age_s`` are left out (a fork about to run a tool, espeak-ng or ffmpeg,
    briefly shows its parent's memory)."""
    ticks = os.sysconf("SC_CLK_TCK")
    uptime = float(Path("/proc/uptime").read_text().split()[0])
    children: dict[int, list[int]] = defaultdict(list)
    started: dict[int, float] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
                children[int(fields[1])].append(int(entry.name))
                started[int(entry.name)] = int(fields[19]) / ticks
            except (OSError, IndexError, ValueError):
                continue
    out: dict[int, tuple[int, int]] = {}
    todo = [pid]
    while todo:
        p = todo.pop()
        if p != pid and uptime - started.get(p, 0.0) < min_age_s:
            continue
        try:
            status = dict(ln.split(":", 1) for ln in Path(f"/proc/{p}/status").read_text().splitlines() if ":" in ln)
        except OSError:
            continue
        if "VmRSS" in status:
            out[p] = (int(status["VmRSS"].split()[0]), int(status.get("RssAnon", "0 kB").split()[0]))
        todo += children.get(p, [])
    return out


def memory(api_pid: int) -> dict:
    """Resident memory of the service in MiB: the API process, the worker processes, their sum; and
    the anonymous part of each (``*_anon_mib``)."""
    mem = tree_memory_kib(api_pid)
    api, api_anon = mem.pop(api_pid, (0, 0))
    workers, workers_anon = sum(m[0] for m in mem.values()), sum(m[1] for m in mem.values())
    return {"api_mib": round(api / 1024, 1), "workers_mib": round(workers / 1024, 1),
            "worker_processes": len(mem), "total_mib": round((api + workers) / 1024, 1),
            "api_anon_mib": round(api_anon / 1024, 1), "workers_anon_mib": round(workers_anon / 1024, 1),
            "total_anon_mib": round((api_anon + workers_anon) / 1024, 1)}
