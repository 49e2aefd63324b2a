"""Flight-envelope watch: rules from Table 4 and section 4.1, live monitor, predictive abort.

Error tree::

    ValueError
    ├── EnvelopeRuleError      inconsistent or unknown rule values
    └── ChannelMapError        the vehicle's channel map is malformed

``EnvelopeWatch`` is pure (samples in, status out); ``EnvelopeMonitor`` runs it on a
``telemetry.link.api.MessageLink`` and calls ``on_abort`` on the receive thread;
``TelemetrySources`` says which messages feed each quantity (an aircraft profile's telemetry).
See docs/envelope.md for the rules, their defaults and the latency budget.
"""

from .monitor import ENVELOPE_MESSAGE_TYPES, ChannelLocator, ChannelMapError, EnvelopeMonitor
from .sources import QUANTITY_SOURCES, SourceDecoder, TelemetrySources, isa_eas_to_tas
from .rules import RULE_NAMES, Alert, EnvelopeRuleError, EnvelopeRules, EnvelopeSample, EnvelopeStatus
from .watch import EnvelopeWatch, Trend

__all__ = [
    "Alert",
    "ChannelLocator",
    "ChannelMapError",
    "ENVELOPE_MESSAGE_TYPES",
    "EnvelopeMonitor",
    "EnvelopeRuleError",
    "EnvelopeRules",
    "EnvelopeSample",
    "EnvelopeStatus",
    "EnvelopeWatch",
    "QUANTITY_SOURCES",
    "RULE_NAMES",
    "SourceDecoder",
    "TelemetrySources",
    "Trend",
    "isa_eas_to_tas",
]
