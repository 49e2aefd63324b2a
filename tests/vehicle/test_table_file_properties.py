"""Property test (hypothesis) for the ground station's table file reader (issue 12).

``inspect_table_file`` on arbitrary bytes and on mutated real table files: a
``TableFileError`` naming the problem, or a ``TableFileInfo`` whose claims were checked (the
``table_sha256`` it reports as claimed is the hash of the data part). Bounded, derandomized.
"""

from __future__ import annotations

import hashlib

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from groundstation.vehicle.errors import TableFileError
from groundstation.vehicle.table_file import content_hash_words, inspect_table_file
from manoeuvre_lib import load_catalogue, render_table

PROPERTY = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])
_VALID = render_table(load_catalogue()["rud-doublet-short-left"].spec).to_file_bytes()


@st.composite
def mutated(draw) -> bytes:
    data = bytearray(_VALID)
    for _ in range(draw(st.integers(1, 5))):
        at = draw(st.integers(0, len(data)))
        action = draw(st.sampled_from(["flip", "insert", "delete", "header"]))
        if action == "flip" and at < len(data):
            data[at] ^= draw(st.integers(1, 255))
        elif action == "insert":
            data[at:at] = draw(st.binary(max_size=20))
        elif action == "delete":
            del data[at:at + draw(st.integers(1, 40))]
        else:
            data[at:at] = draw(st.sampled_from([b"\n# table_sha256: zz\n", b"\n# rate_hz: nan\n", b"\n# samples: 1e9\n",
                                                b"\n# content_hash: sha256:", b"\nt_s,", b"\n#::\n", b"\xff\xfe"]))
    return bytes(data)


@PROPERTY
@given(st.one_of(st.binary(max_size=1000), mutated()))
def test_inspect_table_file_refuses_with_a_reason_or_reports_checked_claims(data):
    try:
        info = inspect_table_file(data)
    except TableFileError as exc:
        assert str(exc).startswith(("table file", "content_hash"))
        return
    start = data.find(b"t_s,") if data.startswith(b"t_s,") else data.find(b"\nt_s,") + 1
    assert info.table_sha256 == hashlib.sha256(data[start:]).hexdigest()
    if info.table_sha256_claimed is not None:
        assert info.table_sha256_claimed == info.table_sha256
    if info.content_hash is not None:
        assert len(content_hash_words(info.content_hash)) == 4


def test_the_unmutated_file_reads_back():
    info = inspect_table_file(_VALID)
    assert info.table_sha256_claimed == info.table_sha256 and info.manoeuvre_id == "rud-doublet-short-left"
