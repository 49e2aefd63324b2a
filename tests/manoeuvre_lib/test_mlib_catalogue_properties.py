"""Property test (hypothesis) for the catalogue loader (issue 12).

``load_catalogue`` on arbitrary TOML text and on mutated versions of the approved catalogue:
its definition error (``ManoeuvreDefinitionError``, naming the field) or a catalogue whose
every entry is a valid definition; never another exception. Bounded, derandomized.
"""

from __future__ import annotations

import tempfile
from importlib import resources
from pathlib import Path

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from manoeuvre_lib import ManoeuvreDefinitionError, load_catalogue

PROPERTY = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])
_TEXT = resources.files("manoeuvre_lib").joinpath("catalogue.toml").read_text(encoding="utf-8")
_LINES = _TEXT.splitlines()
_VALUES = ["0", "-1", "1e309", "nan", "inf", "-inf", "\"\"", "\"x\"", "[]", "[1, 2]", "{}", "true", "1979-05-27",
           "\"stabiliser\"", "\"rudder\"", "\"sweep\"", "\"13211\"", "0.0001", "1e9", "\"up\"", "\"left\"", "[\"a\"]"]


@st.composite
def mutated_catalogue(draw) -> str:
    lines = list(_LINES)
    for _ in range(draw(st.integers(1, 6))):
        at = draw(st.integers(0, len(lines) - 1))
        action = draw(st.sampled_from(["value"] * 6 + ["delete", "duplicate", "insert", "text"]))
        if action == "value" and "=" in lines[at]:
            key = lines[at].split("=", 1)[0]
            lines[at] = f"{key}= {draw(st.sampled_from(_VALUES))}"
        elif action == "delete":
            del lines[at]
        elif action == "duplicate":
            lines.insert(at, lines[at])
        elif action == "insert":
            lines.insert(at, draw(st.sampled_from(["[[manoeuvre]]", "[catalogue]", "[manoeuvre.approval]",
                                                   "id = \"dup\"", "approval = 3", "[x]", "kind = \"sine\""])))
        else:
            lines.insert(at, draw(st.text(max_size=40)))
        if not lines:
            lines = [""]
    return "\n".join(lines)


@PROPERTY
@given(st.one_of(st.text(max_size=400), mutated_catalogue(), mutated_catalogue(), mutated_catalogue()))
def test_catalogue_text_gives_a_catalogue_or_a_definition_error(text):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "catalogue.toml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            catalogue = load_catalogue(path)
        except ManoeuvreDefinitionError as exc:
            assert exc.field and str(exc)
            event(f"refused: {exc.field}")
            return
    event("loaded")
    for entry in catalogue.values():
        assert entry.spec.id and entry.spec.content_hash.startswith("sha256:")
