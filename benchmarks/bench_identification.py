#!/usr/bin/env python3
"""The service's quick-look verdict read from a segment still being written.

``python benchmarks/bench_identification.py [--recording FILE.mcap] [--runs 3]``

A recording (by default the first-flight card flown in the lockstep SITL, light turbulence) is
cut where its data end (no summary, no footer: a segment the recorder is still writing), then
the verdict of its last manoeuvre is computed as the service does it
(``groundstation.app.services.identification_jobs.verdict_job``):

- baseline: ``telemetry.recording.recover_mcap`` of the whole segment, then the quick look
  (what a reader of an unfinished file does without the incremental scan);
- cold: the incremental scan's first read of the segment, the window copy, the quick look;
- warm: the next verdict on the same segment (the scan has read it all; only the window).

Medians of ``--runs``, and the ratios to the baseline of the same run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recording", type=Path, default=None, help="a finished hapgs MCAP (default: fly the card)")
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()

    from groundstation.app.services import identification_jobs as jobs
    from sysid.flight import FIRST_FLIGHT_CARD, fly_card
    from sysid.quicklook import assess
    from sysid.sources import slices_from_recording, to_manoeuvre_data
    from telemetry.recording import Recording
    from telemetry.recording.recover import recover_mcap

    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        source = args.recording
        if source is None:
            source = tmp / "card.mcap"
            t0 = time.monotonic()
            fly_card(FIRST_FLIGHT_CARD, source, turbulence=True, seed=1, settle_s=5.0)
            print(f"flew the first-flight card in the lockstep SITL: {time.monotonic() - t0:.0f} s")
        with Recording(source) as rec:
            last = rec.manoeuvres()[-1]
        data = source.read_bytes()
        summary_start = int.from_bytes(data[-8 - 29:-8][9:17], "little")
        segment = tmp / "flight-1.mcap"
        segment.write_bytes(data[:summary_start])  # as the recorder leaves it while the flight goes on
        print(f"segment {segment.stat().st_size / 1e6:.1f} MB without summary; verdict of {last.manoeuvre_id} "
              f"({last.duration_s:.1f} s)")

        def baseline() -> dict:
            copy = tmp / "recovered.mcap"
            recover_mcap(segment, copy)
            verdict = assess(to_manoeuvre_data(slices_from_recording(copy, manoeuvre_ids=[last.manoeuvre_id])[-1]))
            copy.unlink()
            return json.loads(verdict.to_json())

        def incremental() -> dict:
            ok, answer = jobs.verdict_job(str(segment), last.manoeuvre_id, last.end_ns, str(tmp / "scratch"),
                                          last.start_ns, wait_s=0.0)
            return json.loads(answer)["verdict"]

        base_t, cold_t, warm_t = [], [], []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            expected = baseline()
            base_t.append(time.perf_counter() - t0)
            jobs._scans.clear()
            t0 = time.perf_counter()
            cold = incremental()
            cold_t.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            warm = incremental()
            warm_t.append(time.perf_counter() - t0)
            assert cold == warm == expected, "the window copy must give the whole segment's verdict"
        b, c, w = (statistics.median(x) for x in (base_t, cold_t, warm_t))
        print(f"baseline (recover the whole segment + quick look): median {b:.2f} s  {['%.2f' % x for x in base_t]}")
        print(f"cold (first incremental read + window + quick look): median {c:.2f} s  ratio {c / b:.2f}")
        print(f"warm (next verdict, nothing new to read):           median {w:.2f} s  ratio {w / b:.2f}")
        print(f"verdict: {expected['verdict']} — {expected['reason']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
