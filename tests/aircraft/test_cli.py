"""``hapgs aircraft`` and ``--aircraft`` on the other commands (no vehicle needed for these)."""

from __future__ import annotations

import json

import pytest

from groundstation.aircraft import load_profile
from groundstation.cli import main


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_aircraft_list_show_check_and_parameters(capsys, tmp_path):
    code, out, _ = _run(capsys, "aircraft", "list")
    assert code == 0
    assert out.splitlines()[0].split()[:3] == ["arduplane-sitl", "ardupilot", "4/20"]
    assert "hap-alpha" in out and "(default)" in out and "20/20 approved" in out
    code, out, _ = _run(capsys, "aircraft", "show", "hap-alpha")
    assert code == 0 and "V_S 6.5, V_O 9.1 .. 11, V_NE 14.5 m/s; bank 7 deg; n_z 0.5 .. 1.5" in out
    assert load_profile("hap-alpha").content_hash in out and "start modes HOLD (0)" in out
    code, out, _ = _run(capsys, "aircraft", "show", "arduplane-sitl", "--json")
    data = json.loads(out)
    assert code == 0 and data["profile"]["aircraft"]["autopilot"] == "ardupilot"
    assert sorted(data["catalogue"]["approved"]) == sorted(
        e.spec.id for e in load_profile("arduplane-sitl").catalogue().approved())
    code, out, _ = _run(capsys, "aircraft", "parameters", "arduplane-sitl", "--json")
    assert code == 0 and json.loads(out) == load_profile("arduplane-sitl").player_parameters()
    code, _, err = _run(capsys, "aircraft", "parameters", "hap-alpha")
    assert code == 2 and "not by the ArduPilot Lua player" in err
    bad = tmp_path / "bad.toml"
    bad.write_text('[aircraft]\nname = "x"\nautopilot = "hapgs-sitl"\n[envelope]\nv_s_m_s = 6.5\n')
    code, _, err = _run(capsys, "aircraft", "check", str(bad))
    assert code == 2 and "envelope.v_o_min_m_s is missing" in err and err.count("\n") == 1


def test_catalogue_of_an_aircraft(capsys):
    code, out, _ = _run(capsys, "catalogue", "--aircraft", "arduplane-sitl", "list")
    assert code == 0 and "+arduplane-sitl" in out.splitlines()[0]
    rows = {line.split()[0]: line.split()[-1] for line in out.splitlines()[2:]}
    assert rows["stab-doublet-up"] == "yes" and rows["stab-doublet-down"] == "NO" and rows["ail-121-left"] == "NO"
    code, out, _ = _run(capsys, "catalogue", "--aircraft", "arduplane-sitl", "show", "stab-doublet-down")
    assert code == 0 and "approval: none" in out and "amplitude_deg=1.0" in out
    with pytest.raises(SystemExit) as exc:
        main(["catalogue", "--aircraft", "hap-alpha", "--catalogue", "x.toml", "list"])
    assert exc.value.code == 2 and "not allowed with argument" in capsys.readouterr().err


def test_unapproved_scaled_manoeuvres_never_reach_a_vehicle(capsys):
    # refused before any connection is opened: nothing listens on port 9
    for command in ("upload", "stream"):
        code, _, err = _run(capsys, command, "stab-doublet-down", "--mavlink", "tcp:127.0.0.1:9",
                            "--aircraft", "arduplane-sitl")
        assert code == 2 and "stab-doublet-down is not approved: refusing to send it to a vehicle" in err


def test_stream_dry_run_takes_the_map_from_the_profile(capsys):
    code, out, _ = _run(capsys, "stream", "stab-doublet-up", "--mavlink", "tcp:127.0.0.1:9",
                        "--aircraft", "arduplane-sitl", "--dry-run")
    assert code == 0, out
    stab = next(line for line in out.splitlines() if "stabiliser" in line)
    # 1.0 deg up (negative) at -31.25 us/deg of RC input about 1500
    assert "channel 2: trim 1500, range 1468.75 .. 1531.25 (limits 1000 .. 2000)" in stab
    code, _, err = _run(capsys, "stream", "stab-doublet-up", "--mavlink", "tcp:127.0.0.1:9", "--dry-run")
    assert code == 2 and "aircraft 'hap-alpha' has no RC side" in err


def test_rehearse_only_an_aircraft_of_the_sitl_model(capsys):
    code, _, err = _run(capsys, "rehearse", "stab-doublet-up", "--aircraft", "arduplane-sitl")
    assert code == 2 and "the rehearsal model is the project's SITL of HAP-alpha" in err


@pytest.mark.parametrize("value, message", [("0", "must be in 1..255"), ("256", "must be in 1..255"),
                                            ("x", "must be an integer")])
def test_system_id_is_checked(capsys, value, message):
    with pytest.raises(SystemExit) as exc:
        main(["upload", "stab-doublet-up", "--mavlink", "tcp:127.0.0.1:9", "--system-id", value])
    assert exc.value.code == 2 and message in capsys.readouterr().err
