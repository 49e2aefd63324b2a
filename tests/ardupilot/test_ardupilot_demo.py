"""``hapgs demo --aircraft arduplane-sitl --mavlink CONNECTION`` on the real ArduPlane SITL.

The one-command flight of the README for another autopilot's aircraft: the demo's own service
connects to the airborne SITL (SERIAL2), flies every approved manoeuvre of the profile's
catalogue through the API, and writes the recording, the export slices, one plot per manoeuvre
and a Rerun .rrd; its summary judges the peaks against this aircraft's limits.
"""

from __future__ import annotations

import re

from groundstation.aircraft import load_profile

from .service import configured_player, run_hapgs

PROFILE = load_profile("arduplane-sitl")


def test_demo_flies_the_aircrafts_approved_manoeuvres_on_arduplane(airborne, ardupilot_sitl, tmp_path):
    approved = [i for i in PROFILE.catalogue() if PROFILE.catalogue()[i].approval is not None]
    out = tmp_path / "demo"
    with configured_player(airborne, ardupilot_sitl.serial2_connection, PROFILE):
        proc = run_hapgs("demo", "--aircraft", PROFILE.name, "--mavlink", ardupilot_sitl.serial2_connection,
                         "--out", str(out), timeout_s=400)
    print("\n" + proc.stdout[-3000:] + proc.stderr[-2000:])
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r = PROFILE.rules
    assert re.search(rf"limits\s+>= {r.v_o_min_m_s:g}\s+<= {r.v_o_max_m_s:g}\s+< {r.bank_limit_deg:g}", proc.stdout)
    for manoeuvre_id in approved:
        row = re.search(rf"^{re.escape(manoeuvre_id)}\s+(\w+)\s+([\d.]+)\s+([\d.]+)", proc.stdout, re.M)
        assert row is not None and row.group(1) == "completed", (manoeuvre_id, proc.stdout[-2000:])
        assert r.v_o_min_m_s <= float(row.group(2)) <= float(row.group(3)) <= r.v_o_max_m_s  # V_TAS min/max
    assert (out / "data" / "recordings" / "flight-1.mcap").stat().st_size > 0
    assert (out / "flight.rrd").stat().st_size > 0
    assert len(list((out / "plots").glob("*.png"))) == len(approved)
    assert (out / "export" / "summary.csv").exists()
