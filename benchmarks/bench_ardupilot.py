"""The hapgs Lua player on the real ArduPlane SITL: the numbers of docs/ardupilot.md.

Run: ``python benchmarks/bench_ardupilot.py [--runs 4] [--json FILE]`` (needs ../shared/ardupilot
or HAPGS_ARDUPILOT_DIR; ~4 min on 2 cores).

One SITL (fresh WORKDIR, free instance, SERIAL1), ``hapgs ardupilot install`` (SCHED_LOOP_RATE
200, table rate 100 Hz), take-off at SPEEDUP 5 into CRUISE at ~100 m, then SIM_SPEEDUP 1 for:

1. *Playback timing*: ``--runs`` plays of the ramp test table (every sample its own PWM; START at
   a random phase of the loop each time). Each SERVO_OUTPUT_RAW (100 Hz, every other 200 Hz loop
   tick, ``time_usec`` = vehicle micros when sent) is matched to the table sample it shows; its
   error is ``time_usec − (PLY_T0 + k·10 ms)``. Observations two samples could explain are not
   timed. The error contains the script's wake-up latency, the wait for the next loop tick and the
   time from that tick to the message's send, so it bounds the onset delay from above.
2. *Abort*: ground ABORT in a hold of the table: the COMMAND_ACK round trip (wall), the vehicle
   time from the ABORT's send (latest ATTITUDE time when sent) to PLY_STATE=ABORTED and to the
   first SERVO_OUTPUT_RAW whose elevator is off the held value (the override ended, the autopilot
   drives it again).
3. *Footprint*: SCR_DEBUG_OPTS=2 makes ArduPilot report the scripting heap in use after every
   callback ("Lua: Time: T Mem: M + D"); the CPU share is the "Scripting" thread's CPU time from
   /proc over wall time (T itself is quantised to the SITL's 833 µs physics step). Idle, verifying
   the 77 kB and a 224 kB catalogue table, armed, playing.
4. *Hand-back transient*: a 2 s hold of −1° stabiliser (= +100 µs elevator, the bundle README's
   disturbance) released raw (HPG_REL_MS 0), blended over 500 ms towards the autopilot's own
   demand (HPG_REL_MS 500), and blended into FBWA (HPG_RCV_MODE 5, throttle stick at mid):
   peak pitch / roll excursion from the pre-start attitude in the 10 s after the release, and the
   settling time (last time pitch is > 3° off).
5. *Streaming* (``hapgs stream``, the RC-override fallback, arduplane-sitl profile): ``--runs``
   streams of each of three approved scaled manoeuvres in MANUAL through the real CLI on SERIAL2,
   sending as 255/191 (SYSID_MYGCS stays 255), the bench's link holding the throttle by RC3
   override; the CLI's servo echo: RC_CHANNELS_OVERRIDE handed to the link → first
   SERVO_OUTPUT_RAW (100 Hz) received showing the servo value of each held step, and the rows'
   send lateness.

The bench's own link sends as the pilot's ground station (255, SYSID_MYGCS), so its throttle
override counts; hapgs itself sends as 245 by default.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import re
import statistics
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("MAVLINK20", "1")

from groundstation.cli import main as hapgs_main  # noqa: E402
from protocol.mavlink import PILOT_GCS_SYSTEM_ID  # noqa: E402
from groundstation.vehicle import PLAYER_STATES, VehicleClient  # noqa: E402
from tests.ardupilot.arduplane import MODE_CRUISE, Plane, bundle_missing_reason, start_sitl  # noqa: E402
from tests.ardupilot.conftest import PLAYER_PARAMS  # noqa: E402
from tests.ardupilot.playback import K_AILERON, K_ELEVATOR, K_RUDDER, Output, match_playback, parse_trims  # noqa: E402
from tests.ardupilot.tables import hold_table, ramp_table  # noqa: E402

GAINS = (-100.0, -100.0, -100.0)


def outputs(trims):
    return [Output(1, K_AILERON, trims[1]), Output(2, K_ELEVATOR, trims[2]), Output(4, K_RUDDER, trims[4])]


def fly(p, client, table, during=None):
    client.verify(client.upload_table(table))
    client.arm()
    p.sim_wait(0.7 + random.random() * 0.05)
    since = time.monotonic()
    with p.lock:
        last = list(p.attitude)[-25:]  # the 0.5 s before START
        p.servo.clear()
        p.attitude.clear()
    pre = (statistics.mean(math.degrees(a.pitch) for a in last), statistics.mean(math.degrees(a.roll) for a in last))
    start_ms = p.time_boot_ms()
    client.start()
    p.wait(lambda: p.text_seen("HPG: trim", since), timeout_s=5)
    trims = parse_trims(p.text_seen("HPG: trim", since))
    t0 = p.wait(lambda: next((m.value & 0xFFFFFFFF for m in reversed(p.named) if m.name == "PLY_T0"
                              and m.time_boot_ms >= start_ms), None), timeout_s=5)
    extra = during(p) if during else None
    end = client.wait_player_state(["COMPLETED", "ABORTED"], timeout_s=60)
    return dict(trims=trims, t0=t0, end=end, start_ms=start_ms, since=since, extra=extra, pre=pre)


def state_ms(p, state, after_ms):
    code = PLAYER_STATES.index(state)
    return next((int(m.time_boot_ms) for m in list(p.named)
                 if m.name == "PLY_STATE" and m.value == code and m.time_boot_ms >= after_ms), None)


def first_off(p, t_us, held):
    for m in list(p.servo):
        if ((int(m.time_usec) - t_us) & 0xFFFFFFFF) < 0x80000000 and m.servo2_raw != held:
            return ((int(m.time_usec) - t_us) & 0xFFFFFFFF) / 1000.0
    return None


def recover(p):
    if p.mode != MODE_CRUISE:
        p.set_mode(MODE_CRUISE)
    p.wait_steady(timeout_s=120)


def bench_playback(p, client, runs):
    errors, coverage, per_run = [], [], []
    table = ramp_table()
    for _ in range(runs):
        r = fly(p, client, table)
        p.sim_wait(0.5)
        rep = match_playback(list(p.servo), table, outputs(r["trims"]), GAINS, r["t0"])
        errors += rep.errors_ms
        coverage.append(len(rep.covered) / table.n_samples)
        per_run.append(dict(p50=rep.percentile_ms(50), p99=rep.percentile_ms(99), unmatched=len(rep.unmatched),
                            observed=rep.observed, steps={s: rep.index_steps.count(s) for s in set(rep.index_steps)}))
        recover(p)
    q = statistics.quantiles(errors, n=100)
    return dict(samples_timed=len(errors), p50_ms=statistics.median(errors), p99_ms=q[98], min_ms=min(errors),
                max_ms=max(errors), coverage=coverage, runs=per_run)


def bench_abort(p, client, runs):
    out = []
    for _ in range(runs):
        table = ramp_table(peak_deg=0.5, ramp_s=0.3, hold_s=3.0)
        mark = {}

        def abort(pl):
            pl.sim_wait(0.6 + random.random() * 0.1)
            mark["send_ms"] = pl.time_boot_ms()
            t = time.monotonic()
            client.abort(reason_code=20)
            mark["ack_ms"] = (time.monotonic() - t) * 1000

        r = fly(p, client, table, during=abort)
        p.sim_wait(1.0)
        aborted = state_ms(p, "ABORTED", r["start_ms"])
        held = round(r["trims"][2] + GAINS[0] * 0.5)
        off = first_off(p, (mark["send_ms"] * 1000) & 0xFFFFFFFF, held)
        out.append(dict(ack_wall_ms=mark["ack_ms"], send_to_aborted_ms=aborted - mark["send_ms"],
                        send_to_servo_released_ms=off))
        recover(p)
    return out


DEBUG_RE = re.compile(r"Lua: Time: (\d+) Mem: (-?\d+) \+ (-?\d+)")


def scripting_cpu_s(pid):
    """CPU seconds (user + system) of ArduPilot's "Scripting" thread so far (/proc)."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/comm") as f:
            if f.read().strip() != "Scripting":
                continue
        with open(f"/proc/{pid}/task/{tid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return math.nan


class Phase:
    """Heap in use as ArduPilot reports it after each callback (SCR_DEBUG_OPTS=2, "Lua: Time: T
    Mem: M + D"; T is quantised to the SITL's 833 µs physics step, so CPU comes from /proc)."""

    def __init__(self, p, pid):
        self.p, self.pid = p, pid

    def __enter__(self):
        self.t, self.cpu = time.monotonic(), scripting_cpu_s(self.pid)
        return self

    def __exit__(self, *exc):
        wall = time.monotonic() - self.t
        cpu = scripting_cpu_s(self.pid) - self.cpu
        with self.p.lock:
            rows = [DEBUG_RE.search(t) for ts, t, _ in self.p.texts if ts >= self.t]
        heap = sorted(int(m.group(2)) for m in rows if m)
        self.result = dict(wall_s=wall, scripting_thread_cpu_fraction=cpu / wall, callbacks_per_s=len(heap) / wall,
                           heap_bytes_p50=heap[len(heap) // 2] if heap else None, heap_bytes_max=heap[-1] if heap else None)


def bench_footprint(p, client, pid):
    from groundstation.cli.vehicle import load_approved_table
    p.set_param("SCR_DEBUG_OPTS", 2)
    out = {}
    try:
        with Phase(p, pid) as ph:
            p.sim_wait(3.0)
        out["idle"] = ph.result
        for name in ("ail-121-left", "stab-sweep-up"):
            report = client.upload_table(load_approved_table(name))
            with Phase(p, pid) as ph:
                client.verify(report)
            out[f"verify {name} ({report.size_bytes} B)"] = ph.result
        client.arm()
        with Phase(p, pid) as ph:
            p.sim_wait(2.0)
        out["armed (trim sampling)"] = ph.result
        client.disarm()
        client.verify(client.upload_table(ramp_table()))
        client.arm()
        p.sim_wait(0.7)
        with Phase(p, pid) as ph:
            client.start()
            client.wait_player_state(["COMPLETED", "ABORTED"], timeout_s=30)
        out["playing"] = ph.result
    finally:
        p.set_param("SCR_DEBUG_OPTS", 0)
    recover(p)
    return out


def attitude_after(p, t_ms, p0, r0, window_s=10.0):
    """Pitch / roll relative to the pre-start attitude (p0, r0) from t_ms on: at t_ms, the peak
    excursion, and the settling time (last moment pitch is more than 3 deg off p0)."""
    with p.lock:
        att = [a for a in p.attitude if t_ms <= a.time_boot_ms <= t_ms + window_s * 1000]
    pitch = [(a.time_boot_ms, math.degrees(a.pitch) - p0) for a in att]
    roll = [math.degrees(a.roll) - r0 for a in att]
    late = [t for t, d in pitch if abs(d) > 3.0]
    # also against where it ends up (FBWA holds another pitch than CRUISE): the last 2 s
    tail = [d for t, d in pitch if t >= att[-1].time_boot_ms - 2000]
    final = statistics.mean(tail)
    late_final = [t for t, d in pitch if abs(d - final) > 3.0]
    return dict(pitch_at_start_deg=pitch[0][1], peak_pitch_deg=max(abs(d) for _, d in pitch),
                peak_roll_deg=max(map(abs, roll)),
                settle_s=(max(late) - t_ms) / 1000 if late else 0.0, observed_s=(att[-1].time_boot_ms - t_ms) / 1000,
                final_pitch_deg=final, final_range_deg=max(tail) - min(tail),
                settle_to_final_s=(max(late_final) - t_ms) / 1000 if late_final else 0.0)


class ThrottleStick:
    """RC_CHANNELS_OVERRIDE ch3 = ``pwm`` at 5 Hz: the pilot's throttle, which FBWA and MANUAL need (the
    SITL has no RC input; its idle stick would make them glide)."""

    def __init__(self, p, pwm=1500):
        self.p, self.pwm, self.stop = p, pwm, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        from protocol.mavlink import mavlink
        while not self.stop.wait(0.2):
            self.p.link.send(mavlink.MAVLink_rc_channels_override_message(1, 1, 65535, 65535, self.pwm, 65535,
                                                                          65535, 65535, 65535, 65535))

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()


def bench_handback(p, client, runs):
    out = {}
    configs = (("raw release, CRUISE", 0, -1), ("blended 500 ms, CRUISE", 500, -1),
               ("blended 500 ms, recovery mode FBWA", 500, 5))
    tables = {"+100 us for 2 s (README)": hold_table(hold_deg=-1.0, hold_s=2.0),
              "+30 us for 1 s": hold_table(hold_deg=-0.3, hold_s=1.0)}
    for table_name, table in tables.items():
        for name, rel_ms, rcv in configs:
            key = f"{table_name}, {name}"
            out[key] = []
            for _ in range(runs if table_name.startswith("+30") else 1):
                p.set_param("HPG_REL_MS", rel_ms)
                p.set_param("HPG_RCV_MODE", rcv)
                p.wait_steady(window_s=8.0, timeout_s=120)
                with ThrottleStick(p) if rcv == 5 else contextlib.nullcontext():
                    r = fly(p, client, table)
                    done = state_ms(p, "COMPLETED", r["start_ms"])
                    p.sim_wait(1.0)
                    mode_after = p.mode
                    p.sim_wait(9.5)
                p0, r0 = r["pre"]
                during = attitude_after(p, r["start_ms"], p0, r0, window_s=(done - r["start_ms"]) / 1000)
                after = attitude_after(p, done, p0, r0)
                out[key].append(dict(during_manoeuvre=during, after_release=after, mode_after_release=mode_after))
                print(key, json.dumps(out[key][-1]), flush=True)
                recover(p)
    p.set_param("HPG_REL_MS", 0)
    p.set_param("HPG_RCV_MODE", -1)
    return out


def bench_stream(p, sitl, runs):
    """hapgs stream as 255/191 (SYSID_MYGCS stays 255: the other way of docs/ardupilot.md), MANUAL,
    the bench's link (255/190) holding the throttle."""
    import subprocess

    latencies, lateness, steps, seen = [], [], 0, 0
    for _ in range(runs):
        for manoeuvre in ("stab-doublet-up", "stab-13211-short-up", "rud-doublet-short-left"):
            with ThrottleStick(p, pwm=1550):
                p.set_mode(0)
                proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "stream", manoeuvre, "--mavlink",
                                       f"tcp:127.0.0.1:{sitl.serial2_port}", "--aircraft", "arduplane-sitl",
                                       "--system-id", str(PILOT_GCS_SYSTEM_ID), "--component-id", "191", "--json"],
                                      capture_output=True, text=True, timeout=90, cwd=REPO)
                p.set_mode(MODE_CRUISE)
            data = json.loads(proc.stdout)
            latencies += data["echo"]["latency_s"]
            lateness += data["lateness_s"]
            steps += data["echo"]["steps"]
            seen += data["echo"]["matched"]
            print(manoeuvre, proc.returncode, data["completed"], data["abort_reason"], data["echo"]["matched"], "/", data["echo"]["steps"],
                  [round(1e3 * x, 1) for x in data["echo"]["latency_s"]], flush=True)
            recover(p)
    ms = sorted(1e3 * x for x in latencies)
    late = sorted(1e3 * x for x in lateness)

    def pct(values, q):
        return values[min(len(values) - 1, int(round(q / 100 * (len(values) - 1))))] if values else None

    return dict(steps=steps, seen=seen, echo_ms=dict(p50=pct(ms, 50), p99=pct(ms, 99), min=ms[0] if ms else None,
                                                     max=ms[-1] if ms else None),
                send_lateness_ms=dict(p50=pct(late, 50), p99=pct(late, 99), max=late[-1] if late else None))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--handback-runs", type=int, default=2, help="repeats of the moderate hand-back case")
    ap.add_argument("--only", choices=("playback", "abort", "footprint", "handback", "stream"), action="append",
                    help="run only these parts (repeatable; default all)")
    ap.add_argument("--json")
    args = ap.parse_args()
    reason = bundle_missing_reason()
    if reason:
        print(reason)
        return 2
    sitl = start_sitl(speedup=5)
    result = {}
    try:
        t = time.monotonic()
        assert hapgs_main(["ardupilot", "install", "--mavlink", sitl.connection]) == 0
        result["install_s"] = time.monotonic() - t
        p = Plane(sitl, source_system=PILOT_GCS_SYSTEM_ID)
        p.streams(servo_hz=100)
        for k, v in {**PLAYER_PARAMS, "TKOFF_ALT": 100, "FLIGHT_OPTIONS": 8}.items():
            p.set_param(k, v)
        p.take_off_to_cruise()
        p.set_param("SIM_SPEEDUP", 1)
        p.link.stop_heartbeat()
        p.link.start_heartbeat(rate_hz=2.0)
        p.wait_steady()
        with VehicleClient(p.link) as client:
            parts = {"playback": lambda: bench_playback(p, client, args.runs), "abort": lambda: bench_abort(p, client, 3),
                     "footprint": lambda: bench_footprint(p, client, sitl.pid), "handback": lambda: bench_handback(p, client, args.handback_runs),
                     "stream": lambda: bench_stream(p, sitl, args.runs)}
            for part, run in parts.items():
                if args.only and part not in args.only:
                    continue
                result[part] = run()
                print(json.dumps({part: result[part]}, indent=1, default=str), flush=True)
        p.close()
    finally:
        sitl.stop()
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
