"""Setting up MAVLink 2 signing on the vehicle (SETUP_SIGNING), and confirming it took.

SETUP_SIGNING carries the key in plain text, so it belongs on a trusted link (a cable, USB, the
loopback of the SITL), never on a radio a neighbour can hear. The vehicle answers it with no
message of its own (ArduPilot does not either): the proof is that its next HEARTBEAT is signed
with the new key, which :func:`setup_signing` waits for with the link already checking
signatures. Once a key is set, the vehicle accepts a new SETUP_SIGNING only signed with the
current key, so replacing or removing a key needs it (``current_key``).

Errors::

    ValueError
     └── SigningSetupError   the vehicle did not confirm the new key (or its removal)
"""

from __future__ import annotations

import threading
import time
from typing import Any

from protocol.mavlink import mavlink
from protocol.signing import frame_is_signed, key_fingerprint, signing_timestamp

__all__ = ["setup_signing", "remove_signing", "SigningSetupError"]


class SigningSetupError(ValueError):
    """The vehicle did not confirm: names what was expected and what to try."""


def _heartbeat_after(link: Any, sysid: int, compid: int, *, signed: bool, timeout_s: float) -> bool:
    """Wait for a vehicle HEARTBEAT delivered from now on that is signed (or not).

    While the link checks signatures it delivers only frames signed with its key, so a signed
    one delivered is one signed with that key.
    """
    seen = threading.Event()

    def on_heartbeat(received: Any) -> None:
        msg = received.msg
        if msg.get_srcSystem() == sysid and msg.get_srcComponent() == compid and frame_is_signed(received.raw) == signed:
            seen.set()

    unsubscribe = link.subscribe(on_heartbeat, types=["HEARTBEAT"])
    try:
        return seen.wait(timeout_s)
    finally:
        unsubscribe()


_ATTEMPTS = 3


def _send_and_confirm(link: Any, sysid: int, compid: int, *, new_key: bytes | None, old_key: bytes | None,
                      initial_timestamp: int, timeout_s: float) -> bool:
    """Send SETUP_SIGNING on the old key, listen on the new one; resend if no confirmation.

    A lost SETUP_SIGNING (UDP) is sent again; one that arrived but whose confirmation was lost
    is harmless to send again only while the old key still works, so each attempt goes out
    signed with the old key and the vehicle, already on the new key, refuses the repeat.
    """
    msg = mavlink.MAVLink_setup_signing_message(sysid, compid, list(new_key or bytes(32)), initial_timestamp)
    wait_s = max(1.5, timeout_s / _ATTEMPTS)
    for _ in range(_ATTEMPTS):
        link.set_signing(old_key)
        link.send(msg)
        link.set_signing(new_key)
        if _heartbeat_after(link, sysid, compid, signed=new_key is not None, timeout_s=wait_s):
            return True
    link.set_signing(old_key)
    return False


def setup_signing(link: Any, key: bytes, *, current_key: bytes | None = None, target: tuple[int, int] = (1, 1),
                  timeout_s: float = 10.0) -> str:
    """Give the vehicle ``key`` and switch ``link`` to it; return the key's fingerprint.

    Parameters
    ----------
    link : telemetry.link.MavlinkLink
        A link to the vehicle (signing off, or on with ``current_key``).
    key : bytes
        The new 32-byte key.
    current_key : bytes, optional
        The key the vehicle holds now, if any: SETUP_SIGNING must then be signed with it.
    target : (int, int)
        The vehicle's system and component id.
    timeout_s : float
        How long to wait for the vehicle, seconds (for its heartbeat first, then for a
        heartbeat signed with the new key).

    Raises
    ------
    SigningSetupError
        No vehicle heartbeat, or none signed with the new key within ``timeout_s``.
    """
    sysid, compid = target
    link.set_signing(current_key)
    if not _heartbeat_after(link, sysid, compid, signed=current_key is not None, timeout_s=timeout_s):
        hint = ("it may already hold another key: give it with --current-key-file" if current_key is None
                else "is --current-key-file the key it holds?")
        raise SigningSetupError(f"no heartbeat from vehicle {sysid}/{compid} within {timeout_s:g} s ({hint})")
    if not _send_and_confirm(link, sysid, compid, new_key=key, old_key=current_key,
                             initial_timestamp=signing_timestamp(time.time_ns()), timeout_s=timeout_s):
        raise SigningSetupError(f"vehicle {sysid}/{compid} sent no heartbeat signed with the new key "
                                f"{key_fingerprint(key)} within {timeout_s:g} s: signing not confirmed")
    return key_fingerprint(key)


def remove_signing(link: Any, current_key: bytes, *, target: tuple[int, int] = (1, 1), timeout_s: float = 10.0) -> None:
    """Remove the vehicle's key (SETUP_SIGNING of zeros, signed with ``current_key``) and turn
    signing off on ``link``; confirmed by an unsigned heartbeat.

    Raises
    ------
    SigningSetupError
        The vehicle still signs (or was never heard) after ``timeout_s``.
    """
    sysid, compid = target
    link.set_signing(current_key)
    if not _heartbeat_after(link, sysid, compid, signed=True, timeout_s=timeout_s):
        raise SigningSetupError(f"no heartbeat signed with {key_fingerprint(current_key)} from vehicle "
                                f"{sysid}/{compid} within {timeout_s:g} s")
    if not _send_and_confirm(link, sysid, compid, new_key=None, old_key=current_key, initial_timestamp=0,
                             timeout_s=timeout_s):
        raise SigningSetupError(f"vehicle {sysid}/{compid} still signs after {timeout_s:g} s: key not removed")
