"""The service's links: authenticated UDP datagrams (peer guardian, Target-1 broadcast, range feed; see
``docs/range-feed.md``) and the operator's local control socket.

``codec`` packs/signs datagrams, ``validate`` checks them, ``keys`` loads the pre-shared keys, ``clock``
estimates the peer's clock offset, ``endpoint`` is the asyncio shell (receive, latest value + age, send);
``operator_socket`` is the Unix control socket (server and client); ``range_driver`` is the reference
range-sensor driver that feeds the range link.
"""

from companion.links.clock import ClockOffsetEstimator, RangePair, pair_ranges
from companion.links.codec import Datagram, Kind, MissionDigest, PeerState, Ping, Pong, Range, Target1
from companion.links.endpoint import Clocks, LinkEndpoint, PeriodicSender, Received, Signer, open_endpoint
from companion.links.keys import KeyFileError, LinkKeys, load_keys
from companion.links.validate import (
    DatagramValidator,
    Rejection,
    ValidatorConfig,
    ValueLimits,
    peer_link_config,
    range_feed_config,
    target1_config,
)

__all__ = [
    "ClockOffsetEstimator",
    "Clocks",
    "Datagram",
    "DatagramValidator",
    "KeyFileError",
    "Kind",
    "LinkEndpoint",
    "LinkKeys",
    "MissionDigest",
    "PeerState",
    "PeriodicSender",
    "Ping",
    "Pong",
    "Range",
    "RangePair",
    "Received",
    "Rejection",
    "Signer",
    "Target1",
    "ValidatorConfig",
    "ValueLimits",
    "load_keys",
    "open_endpoint",
    "pair_ranges",
    "peer_link_config",
    "range_feed_config",
    "target1_config",
]
