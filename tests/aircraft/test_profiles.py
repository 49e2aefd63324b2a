"""Aircraft profiles: HAP-alpha is the paper's numbers, the ArduPlane SITL's its own; validation names the field."""

from __future__ import annotations

import copy
import re
import tomllib
from importlib import resources

import pytest

from groundstation.aircraft import (DEFAULT_PROFILE, AircraftProfile, AircraftProfileError, load_profile,
                                    packaged_profiles, parse_profile)
from groundstation.aircraft.profile import PLAYER_PARAMETER_RANGES
from groundstation.envelope import EnvelopeRules, TelemetrySources
from manoeuvre_lib import (DEFAULT_RATE_LIMIT_DEG_S, SURFACE_LIMITS_DEG, Surface, catalogue_to_toml, load_catalogue,
                           make_approval)
from onboard.ardupilot import PLAYER_SCRIPT
from protocol.player import FlightMode
from sim_bridge.autopilot.messages import pwm_from_deflection


def _document(name: str) -> dict:
    return tomllib.loads(resources.files("groundstation.aircraft.profiles").joinpath(f"{name}.toml").read_text())


def test_packaged_profiles_and_the_default():
    assert packaged_profiles() == ["arduplane-sitl", "hap-alpha"]
    assert DEFAULT_PROFILE == "hap-alpha"
    assert load_profile() == load_profile("hap-alpha")
    assert load_profile("arduplane-sitl") != load_profile("hap-alpha")


def test_hap_alpha_is_the_papers_numbers_and_todays_constants():
    p = load_profile("hap-alpha")
    r = p.rules
    # Table 4 (m/s), the bank limit of section 4.3, n_z of section 5, loads of section 4.1
    assert (r.v_s_m_s, r.v_o_min_m_s, r.v_o_max_m_s, r.v_ne_m_s) == (6.5, 9.1, 11.0, 14.5)
    assert r.bank_limit_deg == 7.0 and (r.nz_min, r.nz_max) == (0.5, 1.5) and r.load_ratio_limit == 0.5
    assert r == EnvelopeRules()  # every rule exactly what the service used before profiles
    assert p.rate_limit_deg_s == 30.0 == DEFAULT_RATE_LIMIT_DEG_S
    assert p.surface_limits_deg == {s.value: v for s, v in SURFACE_LIMITS_DEG.items()}
    assert p.start_mode_table() == {FlightMode.HOLD.value: "HOLD"}
    assert p.mode_names() == {m.value: m.name for m in FlightMode}
    assert p.sources == TelemetrySources() and p.surface_source == "channels" and not p.message_rates_hz
    assert p.autopilot == "hapgs-sitl" and p.onboard is None and p.stream_map() is None
    assert p.catalogue().content_hash == load_catalogue().content_hash
    assert len(p.catalogue().approved()) == 20
    # the SITL's SERVO_OUTPUT_RAW: servo1..3, 1500 us at trim, +-500 us at +-15 deg
    for surface, servo in (("stabiliser", 1), ("aileron", 2), ("rudder", 3)):
        out = p.output(surface)
        assert out.servo == servo
        for deg in (-15.0, -3.0, 0.0, 2.5, 10.0):
            assert round(out.pwm(deg)) == pwm_from_deflection(deg, 15.0)
    with pytest.raises(AircraftProfileError, match="not by the ArduPilot Lua player"):
        p.player_parameters()


def test_arduplane_profile_gives_the_lua_player_its_parameters():
    p = load_profile("arduplane-sitl")
    params = p.player_parameters()
    lua = PLAYER_SCRIPT.read_text()
    table = re.search(r"local PARAMS = \{(.*?)\n\}", lua, re.DOTALL).group(1)
    ranges = {f"HPG_{n}": (float(lo), float(hi)) for n, _d, lo, hi in
              re.findall(r'\{ "([A-Z_]+)", (-?[\d.]+), (-?[\d.]+), (-?[\d.]+) \}', table)}
    assert set(params) == set(ranges) == set(PLAYER_PARAMETER_RANGES)  # every parameter the script declares
    assert {k: v[:2] for k, v in PLAYER_PARAMETER_RANGES.items()} == ranges
    assert all(ranges[k][0] <= v <= ranges[k][1] for k, v in params.items())
    assert params["HPG_MODES"] == (1 << 5) | (1 << 6) | (1 << 7)  # FBWA, FBWB, CRUISE
    assert p.start_mode_table() == {5: "FBWA", 6: "FBWB", 7: "CRUISE"} and p.stream_mode_table() == {0: "MANUAL"}
    assert (params["HPG_VS"], params["HPG_VNE"]) == (p.rules.v_s_m_s, p.rules.v_ne_m_s)
    assert params["HPG_STAB_USD"] == p.output("stabiliser").pwm_per_deg == -25.0
    assert p.sources.v_tas == ("VFR_HUD.airspeed_eas",) and p.sources.nz == ("SCALED_IMU.zacc",)
    assert p.sources.load_ratio == () and p.surface_source == "SERVO_OUTPUT_RAW"
    assert "SERVO_OUTPUT_RAW" in p.message_rates_hz and "SCALED_IMU" in p.sources.message_types
    rc = p.stream_map()["surfaces"]
    assert {s: v["channel"] for s, v in rc.items()} == {"stabiliser": 2, "aileron": 1, "rudder": 4}
    # the RC side lands on the servo side: RC 1000..2000 -> SERVO 1100..1900 about 1500 (0.8 us per us)
    for surface, v in rc.items():
        assert v["pwm_per_deg"] * 0.8 == pytest.approx(p.output(surface).pwm_per_deg)


def test_a_scaled_catalogue_has_its_own_hashes_and_only_its_own_approvals():
    p = load_profile("arduplane-sitl")
    original, scaled = load_catalogue(), p.catalogue()
    assert list(scaled) == list(original)
    factors = _document("arduplane-sitl")["catalogue"]["scale"]
    for manoeuvre_id, entry in scaled.items():
        base = original[manoeuvre_id].spec
        assert entry.spec.content_hash != base.content_hash
        assert entry.spec.amplitude_deg == pytest.approx(base.amplitude_deg * factors["amplitude"][base.surface.value])
        if base.base_duration_s is not None:
            assert entry.spec.base_duration_s == pytest.approx(base.base_duration_s * factors["time"])
        if base.f_end_hz is not None:
            assert entry.spec.f_end_hz == pytest.approx(base.f_end_hz / factors["time"])
        # Table 5's approval is for the original hash: it never approves the scaled definition
        assert entry.approval is None or entry.approval.content_hash == entry.spec.content_hash
    approved = {e.spec.id for e in scaled.approved()}
    assert approved == {a["id"] for a in _document("arduplane-sitl")["catalogue"]["approval"]}
    assert len(approved) >= 3 and "ail-121-left" not in approved


def test_an_approval_of_another_hash_approves_nothing():
    data = _document("arduplane-sitl")
    data["catalogue"]["approval"][0]["content_hash"] = "sha256:" + "0" * 64
    profile = AircraftProfile.from_dict(data)
    entry = profile.catalogue()[data["catalogue"]["approval"][0]["id"]]
    assert entry.approval is not None and not entry.is_approved


def test_round_trip_keeps_the_content_hash():
    for name in packaged_profiles():
        p = load_profile(name)
        again = AircraftProfile.from_dict(p.to_dict())
        assert again.content_hash == p.content_hash and again.to_dict() == p.to_dict()


def _edited(name, edit):
    data = copy.deepcopy(_document(name))
    edit(data)
    return data


@pytest.mark.parametrize("name, edit, message", [
    ("hap-alpha", lambda d: d["envelope"].pop("v_s_m_s"), r"envelope\.v_s_m_s is missing"),
    ("hap-alpha", lambda d: d["envelope"].update(v_o_min_m_s=12.0), r"v_o_max_m_s=11.0 must be greater than v_o_min_m_s=12.0"),
    ("hap-alpha", lambda d: d["envelope"].update(bank_limit=3), r"unknown envelope rule\(s\): bank_limit"),
    ("hap-alpha", lambda d: d["surfaces"]["stabiliser"].update(limit_deg=60.0), r"surfaces\.stabiliser\.limit_deg = 60\.0 must be <= 45"),
    ("hap-alpha", lambda d: d["surfaces"].update(rate_limit_deg_s=0), r"surfaces\.rate_limit_deg_s = 0 must be > 0"),
    ("hap-alpha", lambda d: d["outputs"]["stabiliser"].update(function=4), r"outputs\.stabiliser\.function = 4 is not a servo function of the stabiliser"),
    ("hap-alpha", lambda d: d["outputs"]["aileron"].update(pwm_trim=2100), r"outputs\.aileron\.pwm_trim = 2100 must lie strictly between pwm_min 1000 and pwm_max 2000"),
    ("hap-alpha", lambda d: d["outputs"]["rudder"].update(servo=1), r"outputs surfaces share a servo output"),
    ("hap-alpha", lambda d: d["outputs"]["rudder"].update(rc_channel=4), r"outputs\.rudder\.rc_per_deg is missing"),
    ("hap-alpha", lambda d: d["modes"].update(start=["CRUISE"]), r"modes\.start names 'CRUISE', which is not in \[modes\.numbers\]"),
    ("hap-alpha", lambda d: d["telemetry"].update(v_tas=["AIRSPEED.tas"]), r"telemetry\.v_tas: unknown source 'AIRSPEED\.tas'"),
    ("hap-alpha", lambda d: d["telemetry"].update(rates_hz={"VFR_HUDX": 10}), r"telemetry\.rates_hz\.VFR_HUDX is not a MAVLink"),
    ("hap-alpha", lambda d: d["telemetry"].update(surfaces="RC_CHANNELS"), r"telemetry\.surfaces = 'RC_CHANNELS' must be one of"),
    ("hap-alpha", lambda d: d.update(onboard={"gcs_timeout_s": 2.0}), r"onboard is only for autopilot 'ardupilot'"),
    ("hap-alpha", lambda d: d.update(payload={}), r"payload is not a known field"),
    ("hap-alpha", lambda d: d["aircraft"].update(autopilot="px4"), r"aircraft\.autopilot = 'px4' must be one of"),
    ("arduplane-sitl", lambda d: d["outputs"].pop("rudder"), r"outputs\.rudder is missing"),
    ("arduplane-sitl", lambda d: d["outputs"]["aileron"].update(pwm_per_deg=-250.0),
     r"outputs\.aileron\.pwm_per_deg gives HPG_AIL_USD = -250, outside the Lua player's range -200 \.\. 200"),
    ("arduplane-sitl", lambda d: d["onboard"].update(outer_margin_m_s=8.0), r"onboard\.outer_margin_m_s gives HPG_OUT_MARG = 8"),
    ("arduplane-sitl", lambda d: d["onboard"].update(recovery_mode="HOVER"), r"onboard\.recovery_mode = 'HOVER' is not in"),
    ("arduplane-sitl", lambda d: d["catalogue"].update(path="x.toml"), r"catalogue\.scale cannot be combined with catalogue\.path"),
    ("arduplane-sitl", lambda d: d["catalogue"]["scale"].update(time=0), r"scale\.time = 0 must be a number in \(0, 100\]"),
    ("arduplane-sitl", lambda d: d["catalogue"]["approval"][0].update(id="stab-nothing"), r"approval for unknown manoeuvre id 'stab-nothing'"),
])
def test_a_bad_profile_names_the_field_and_the_limit(name, edit, message):
    data = _edited(name, edit)
    with pytest.raises(AircraftProfileError, match=message):
        profile = AircraftProfile.from_dict(data)
        profile.catalogue()  # catalogue errors surface when the catalogue is built


def test_an_approved_definition_beyond_the_aircrafts_limit_is_refused():
    data = _edited("arduplane-sitl", lambda d: d["surfaces"]["stabiliser"].update(limit_deg=0.8))
    with pytest.raises(AircraftProfileError, match=r"stab-doublet-up: amplitude_deg 1 gives a peak deflection of 1 deg, "
                                                   r"beyond the stabiliser limit of aircraft 'arduplane-sitl', "
                                                   r"surfaces\.stabiliser\.limit_deg = 0\.8 deg"):
        AircraftProfile.from_dict(data).catalogue()


def test_a_profile_file_with_a_catalogue_of_its_own(tmp_path):
    # an own catalogue: two Table 5 definitions, one approved anew, one left unapproved
    original = load_catalogue()
    from manoeuvre_lib import Catalogue, CatalogueEntry

    keep = original["stab-doublet-up"].spec
    entries = [CatalogueEntry(keep, make_approval(keep, approved_by="A. Approver", basis="own test card")),
               CatalogueEntry(original["rud-doublet-short-left"].spec, None)]
    (tmp_path / "own.toml").write_text(catalogue_to_toml(Catalogue(entries, version="own-1")))
    text = resources.files("groundstation.aircraft.profiles").joinpath("hap-alpha.toml").read_text()
    text = text.replace('name = "hap-alpha"', 'name = "hap-alpha-own"') + '\n[catalogue]\npath = "own.toml"\n'
    (tmp_path / "profile.toml").write_text(text)
    profile = load_profile(str(tmp_path / "profile.toml"))
    catalogue = profile.catalogue()
    assert catalogue.version == "own-1" and [e.spec.id for e in catalogue.approved()] == ["stab-doublet-up"]
    assert profile.rules == EnvelopeRules()
    (tmp_path / "own.toml").unlink()
    with pytest.raises(AircraftProfileError, match=r"catalogue\.path 'own\.toml' does not exist"):
        load_profile(str(tmp_path / "profile.toml")).catalogue()


def test_unknown_names_files_and_bad_toml(tmp_path):
    with pytest.raises(AircraftProfileError, match=r"unknown aircraft 'hap-beta': packaged profiles are arduplane-sitl, hap-alpha"):
        load_profile("hap-beta")
    with pytest.raises(AircraftProfileError, match=r"does not exist"):
        load_profile(str(tmp_path / "missing.toml"))
    (tmp_path / "bad.toml").write_text("[aircraft\nname=")
    with pytest.raises(AircraftProfileError, match=r"is not valid TOML"):
        load_profile(str(tmp_path / "bad.toml"))
    with pytest.raises(AircraftProfileError, match=r"aircraft is missing"):
        parse_profile("[envelope]\nv_s_m_s = 1\n")


def test_surface_enum_and_profile_surfaces_agree():
    assert tuple(s.value for s in Surface) == ("stabiliser", "aileron", "rudder")
