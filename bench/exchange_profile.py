"""Where one lockstep exchange's CPU goes, per process and thread, on a real stack (not a test).

Starts tandem-sim and tandem-fc (and the recorder unless ``--no-recorder``) as separate
processes on private ports, as bench/sil_rtf.py does, and flies the step-start spiral
(``--duration`` s of sim time, default 60). Over the flight it reads every thread's CPU time
(/proc/PID/task/TID/stat, user + system) and reports it per exchange (one state out of the
simulator and one rotor command back: 100 per simulated second by default), idle-corrected
as sil_rtf does; the thread names say whose it is (Python's main thread, Zenoh's runtime
threads ``rx-*``, ``tx-*``, ``app-*``, ``net-*``, ``acc-*``, the bus's housekeeper). CPU time
depends much less on the machine's load than wall time does.

With ``--py-spy`` (py-spy installed in the environment; not a project dependency) it also
samples the sim's and the fc's Python stacks during the flight (``--rate`` Hz,
non-blocking) and prints each process's functions by own ("self") and total ("incl.") share
of the samples that were on a CPU, the hot paths of an exchange.

    python bench/exchange_profile.py [--duration 60] [--py-spy] [--rate 400] [--top 25]
"""

from __future__ import annotations

import argparse
import collections
import datetime
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import CLOCK_TICKS, cpu_model  # noqa: E402
from common.timing import load_timing  # noqa: E402
from tests.sil import Node, gcs, make_config_dir, summary_of, wait_heard  # noqa: E402

IDLE_S = 2.0  # s: each thread's idle CPU rate is measured over this before the flight


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds of every thread of ``pid`` by "name/tid" (threads that ended are gone)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            raw = (task / "stat").read_text()
        except OSError:
            continue
        name = raw[raw.index("(") + 1 : raw.rindex(")")]
        fields = raw.rsplit(")", 1)[1].split()
        out[f"{name}/{task.name}"] = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS
    return out


def wakeups(pid: int) -> int:
    """Voluntary context switches of every thread of ``pid`` so far: each is a wait that
    ended in a wake-up (a thread blocked on a queue, a lock or a socket)."""
    n = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            status = (task / "status").read_text()
        except OSError:
            continue
        n += int(status.split("voluntary_ctxt_switches:", 1)[1].split()[0])
    return n


def group(name_tid: str) -> str:
    """A thread's group: its name with Zenoh's worker index dropped (rx-0, rx-1 -> rx)."""
    name = name_tid.split("/", 1)[0]
    return name.rstrip("0123456789").rstrip("-") or name


def per_exchange_ms(before, after, idle, outside_s, exchanges, main_tid) -> dict[str, float]:
    """CPU ms per exchange by thread group (the main thread as "main"), idle-corrected."""
    out: dict[str, float] = collections.defaultdict(float)
    for k, t1 in after.items():
        t0 = before.get(k, 0.0)
        rate = (t0 - idle.get(k, t0)) / IDLE_S
        g = "main" if k.endswith(f"/{main_tid}") else group(k)
        out[g] += (t1 - t0 - rate * outside_s) * 1e3 / exchanges
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def spy(pid: int, path: Path, rate: int) -> subprocess.Popen:
    exe = shutil.which("py-spy", path=str(Path(sys.executable).parent)) or "py-spy"
    return subprocess.Popen(
        [exe, "record", "-p", str(pid), "-o", str(path), "-f", "raw", "-r", str(rate),
         "--nonblocking", "-t"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )  # fmt: skip


def hot_functions(path: Path, top: int) -> tuple[int, list[tuple[str, float, float]]]:
    """(samples, [(function, self %, inclusive %)]) of a py-spy raw (collapsed) file."""
    own: collections.Counter = collections.Counter()
    incl: collections.Counter = collections.Counter()
    total = 0
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        n = int(count)
        frames = [f.split(" (")[0] + " " + f.rsplit("/", 1)[-1].split(":")[0].rstrip(")")
                  for f in stack.split(";")[1:]]  # fmt: skip
        total += n
        if frames:
            own[frames[-1]] += n
        for f in set(frames):
            incl[f] += n
    rows = [(f, 100.0 * own[f] / total, 100.0 * incl[f] / total) for f, _ in own.most_common(top)]
    return total, rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="sim seconds (default 60)")
    parser.add_argument("--no-recorder", action="store_true")
    parser.add_argument("--preset", help="sim and fc preset (paper, held)")
    parser.add_argument("--py-spy", action="store_true", help="sample the Python stacks too")
    parser.add_argument("--rate", type=int, default=400, help="py-spy samples per second")
    parser.add_argument("--top", type=int, default=25, help="functions listed per process")
    args = parser.parse_args()
    preset = ["--preset", args.preset] if args.preset else []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        cfg = make_config_dir(tmp)
        period_s = load_timing(cfg, args.preset).actuator_period_s  # one exchange each
        nodes = {
            "sim": Node("sim", ["tandem-sim", "--config", str(cfg), *preset], tmp),
            "fc": Node("fc", ["tandem-fc", "run", "--config", str(cfg), *preset], tmp),
        }
        if not args.no_recorder:
            nodes["recorder"] = Node(
                "recorder", ["tandem-recorder", "--config", str(cfg), "--out", str(tmp)], tmp
            )
        spies = []
        try:
            if not wait_heard(cfg, tuple(nodes)):
                raise SystemExit("nodes not heard:\n" + "\n".join(n.log() for n in nodes.values()))
            pids = {name: n.proc.pid for name, n in nodes.items()}
            idle = {name: thread_cpu(pid) for name, pid in pids.items()}
            time.sleep(IDLE_S)
            before = {name: thread_cpu(pid) for name, pid in pids.items()}
            woken = {name: wakeups(pid) for name, pid in pids.items()}
            if args.py_spy:
                spies = [(name, tmp / f"{name}.txt", None) for name in ("sim", "fc")]
                spies = [(n, p, spy(pids[n], p, args.rate)) for n, p, _ in spies]
                time.sleep(0.5)
            t0 = time.monotonic()
            fly = gcs(cfg, "fly", "spiral", "--no-blend", "--duration", str(args.duration),
                      "--json", "--wall-timeout", "600", timeout=900)  # fmt: skip
            command_s = time.monotonic() - t0
            after = {name: thread_cpu(pid) for name, pid in pids.items()}
            woken = {name: wakeups(pid) - woken[name] for name, pid in pids.items()}
            for _, _, proc in spies:
                proc.send_signal(signal.SIGINT)  # py-spy writes its file on an interrupt
            for _, _, proc in spies:
                proc.wait(timeout=30)
            summary = summary_of(fly)
            hot = {name: hot_functions(path, args.top) for name, path, _ in spies if path.exists()}
        finally:
            for node in nodes.values():
                node.stop(timeout=30)
    exchanges = round(summary["sim_s"] / period_s)
    outside_s = max(command_s - summary["wall_s"], 0.0)
    cpu = {
        name: per_exchange_ms(before[name], after[name], idle[name], outside_s, exchanges, pid)
        for name, pid in pids.items()
    }
    print(
        f"{summary['result']}: sim {summary['sim_s']:.1f} s in {summary['wall_s']:.2f} s wall "
        f"(RTF {summary['sim_s'] / summary['wall_s']:.1f}x), {exchanges} exchanges, "
        f"wall {summary['wall_s'] * 1e3 / exchanges:.3f} ms per exchange; "
        f"load {os.getloadavg()[0]:.1f}"
    )
    for name, groups in cpu.items():
        total = sum(groups.values())
        parts = ", ".join(f"{g} {v:.3f}" for g, v in groups.items() if abs(v) >= 0.005)
        print(
            f"  {name:9s} CPU {total:.3f} ms per exchange: {parts}; "
            f"{woken[name] / exchanges:.1f} wake-ups per exchange"
        )
    for name, (samples, rows) in hot.items():
        print(f"\n{name}: {samples} samples on CPU (self %, incl. %)")
        for f, s, i in rows:
            print(f"  {s:5.1f} {i:5.1f}  {f}")
    print(
        json.dumps(
            {
                "rtf": round(summary["sim_s"] / summary["wall_s"], 2),
                "exchanges": exchanges,
                "wall_ms_per_exchange": round(summary["wall_s"] * 1e3 / exchanges, 4),
                "wakeups_per_exchange": {n: round(w / exchanges, 2) for n, w in woken.items()},
                "cpu_ms_per_exchange": {
                    n: {g: round(v, 4) for g, v in groups.items()} for n, groups in cpu.items()
                },
                "result": summary["result"],
                "preset": args.preset,
                "machine": cpu_model(),
                "load": os.getloadavg(),
                "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            }
        )
    )


if __name__ == "__main__":
    main()
