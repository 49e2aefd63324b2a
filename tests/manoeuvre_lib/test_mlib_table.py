"""Rendering to time-indexed tables and the hapgs-table 1 file format of docs/protocol.md."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from manoeuvre_lib import (
    ManoeuvreDefinitionError,
    Surface,
    Table,
    TableFormatError,
    design,
    render_table,
)

HEADER = "t_s,stabiliser_deg,aileron_deg,rudder_deg"


def test_csv_has_exact_header_and_starts_and_ends_at_trim(catalogue):
    table = render_table(catalogue["stab-13211-long-down"].spec)
    lines = table.to_csv().splitlines()
    assert lines[0] == HEADER
    assert not any(line.startswith("#") for line in lines)
    assert lines[1] == "0.000000,0.000000,0.000000,0.000000"
    assert lines[-1].split(",")[1:] == ["0.000000"] * 3
    assert len(lines) == table.n_samples + 1
    t = np.array([float(line.split(",")[0]) for line in lines[1:]])
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-9)


@pytest.mark.parametrize("manoeuvre_id", ["stab-doublet-up", "ail-sine-right", "rud-sweep-left"])
def test_only_the_manoeuvre_surface_moves(catalogue, manoeuvre_id):
    spec = catalogue[manoeuvre_id].spec
    table = render_table(spec)
    for surface in Surface:
        column = table.column(surface)
        assert np.any(column != 0.0) == (surface is spec.surface)


def test_table_rate_and_ideal_option(catalogue):
    spec = catalogue["ail-121-left"].spec
    t50 = render_table(spec, rate_hz=50.0)
    assert t50.rate_hz == 50.0
    assert t50.t_s[1] == pytest.approx(0.02)
    ideal = render_table(spec, ideal=True)
    executed = render_table(spec)
    assert np.max(np.abs(np.diff(ideal.aileron_deg))) == pytest.approx(20.0)  # +10 -> -10 jump
    assert np.max(np.abs(np.diff(executed.aileron_deg))) <= 0.3 + 1e-6
    assert ideal.aileron_deg[0] == 0.0 and ideal.aileron_deg[-1] == 0.0
    # a Manoeuvre designed at another rate is redesigned
    assert render_table(design(spec), rate_hz=50.0).n_samples == t50.n_samples


def test_file_round_trip(catalogue):
    spec = catalogue["stab-13211-short-up"].spec
    table = render_table(spec)
    data = table.to_file_bytes()
    text = data.decode("utf-8")
    lines = text.split("\n")
    assert lines[0] == "# hapgs-table 1"
    assert lines[1] == "# manoeuvre_id: stab-13211-short-up"
    assert lines[2] == f"# content_hash: {spec.content_hash}"
    assert lines[4] == "# rate_hz: 100"
    assert lines[5] == "# rate_limit_deg_s: 30"
    assert lines[6] == f"# samples: {table.n_samples}"
    assert lines[7] == HEADER
    body = data[data.index(HEADER.encode()) :]
    assert lines[3] == f"# table_sha256: {hashlib.sha256(body).hexdigest()}"
    assert body.decode() == table.to_csv()
    back = Table.from_file_bytes(data)
    assert (back.manoeuvre_id, back.content_hash, back.rate_hz, back.rate_limit_deg_s) == (
        table.manoeuvre_id, table.content_hash, table.rate_hz, table.rate_limit_deg_s)
    for name in ("t_s", "stabiliser_deg", "aileron_deg", "rudder_deg"):
        np.testing.assert_allclose(getattr(back, name), getattr(table, name), atol=5e-7)
    back.check_limits()
    assert back.to_file_bytes() == data


def test_sweep_table_fits_the_player_size_limit(catalogue):
    assert len(render_table(catalogue["stab-sweep-up"].spec).to_file_bytes()) < 1024 * 1024


def _good(catalogue) -> bytes:
    return render_table(catalogue["stab-doublet-down"].spec).to_file_bytes()


def _resign(data: bytes) -> bytes:
    """Recompute table_sha256 so that a later check is reached."""
    head, _, body = data.partition(HEADER.encode())
    body = HEADER.encode() + body
    lines = head.decode().split("\n")
    lines = [f"# table_sha256: {hashlib.sha256(body).hexdigest()}" if l.startswith("# table_sha256") else l
             for l in lines]
    return "\n".join(lines).encode() + body


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.replace(b"# hapgs-table 1", b"# hapgs-table 2"), "format"),
        (lambda d: d.replace(b"0.010000,0.200000", b"0.010000,0.300000"), "table_sha256"),
        (lambda d: d.replace(b"# samples: ", b"# sample: "), "samples"),
        (lambda d: _resign(d.replace(b"# samples: 235", b"# samples: 236")), "samples"),
        (lambda d: _resign(d.replace(b"0.010000,0.200000", b"0.011000,0.200000")), "t_s"),
        (lambda d: _resign(d.replace(b"0.010000,0.200000,0.000000,0.000000", b"0.010000,0.200000,0.000000")), "row"),
        (lambda d: _resign(d.replace(b"0.010000,0.200000", b"0.010000,abc")), "row"),
        (lambda d: d.replace(b"# rate_hz: 100", b"# rate_hz: fast"), "rate_hz"),
        (lambda d: d.replace(b"content_hash: sha256:", b"content_hash: md5:"), "content_hash"),
        (lambda d: d.replace(HEADER.encode(), b"t,stab,ail,rud"), "header"),
        (lambda d: b"\xff" + d, "encoding"),
    ],
)
def test_bad_table_files_name_the_field(catalogue, mutate, field):
    data = mutate(_good(catalogue))
    with pytest.raises(TableFormatError) as info:
        Table.from_file_bytes(data)
    assert info.value.field == field
    assert isinstance(info.value, ManoeuvreDefinitionError)


def test_check_limits_refuses_rate_and_position_violations(catalogue):
    table = render_table(catalogue["stab-doublet-down"].spec)
    with pytest.raises(ManoeuvreDefinitionError, match="stabiliser_deg.*beyond rate_limit_deg_s = 20"):
        table.check_limits(rate_limit_deg_s=20.0)
    limits = {Surface.STABILISER: 5.0, Surface.AILERON: 15.0, Surface.RUDDER: 15.0}
    with pytest.raises(ManoeuvreDefinitionError, match="position limit of 5 deg"):
        table.check_limits(position_limits_deg=limits)
    shifted = Table(t_s=table.t_s, stabiliser_deg=table.stabiliser_deg + 0.1, aileron_deg=table.aileron_deg,
                    rudder_deg=table.rudder_deg, rate_hz=100.0, manoeuvre_id="x", content_hash=table.content_hash,
                    rate_limit_deg_s=30.0)
    with pytest.raises(ManoeuvreDefinitionError, match="first and last rows must be trim"):
        shifted.check_limits()


def test_table_arrays_are_read_only(catalogue):
    table = render_table(catalogue["stab-doublet-down"].spec)
    with pytest.raises(ValueError):
        table.stabiliser_deg[3] = 1.0
