"""Fixtures of the telemetry tests (helpers live in tm_traffic.py)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tm_traffic import Vehicle


@pytest.fixture
def udp_link() -> Iterator:
    from telemetry.link import open_link

    link = open_link("udpin:127.0.0.1:0")
    yield link
    link.close()


@pytest.fixture
def vehicle(udp_link) -> Iterator[Vehicle]:
    v = Vehicle(udp_link.local_address)
    yield v
    v.close()
