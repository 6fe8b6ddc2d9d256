"""The byte side of a vehicle link: transport lifetime, signing, frames in, frames out.

:class:`Connection` owns the transport (opened through an injected factory, retried while
the far end starts), the frame decoder with its signature check, and the encoder that signs
and numbers every outgoing frame.  It knows nothing about what the frames mean.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink.endpoints import Endpoint
from swarm_service.mavlink.errors import LinkClosed, LinkError, LinkTimeout
from swarm_service.mavlink.framing import FrameDecoder, RawFrame
from swarm_service.mavlink.signing import (
    OutgoingTimestamps,
    SignatureVerifier,
    SigningConfig,
    radio_status_only,
    wall_clock_timestamp,
)
from swarm_service.mavlink.telemetry import Telemetry
from swarm_service.mavlink.transport import Transport, open_transport

Clock = Callable[[], float]
Sleep = Callable[[float], None]
TransportFactory = Callable[[Endpoint, float], Transport]
Frames = list[tuple[RawFrame, Telemetry | None]]


class Connection:
    """One transport to ``endpoint``, speaking as ``(sysid, own_component)``.

    With ``signing`` every outgoing frame is signed (MAVLink 2, ``signing.link_id``) with a
    timestamp from :class:`~swarm_service.mavlink.signing.OutgoingTimestamps` (persisted in
    ``signing.timestamp_store``), and every incoming frame goes through our
    :class:`~swarm_service.mavlink.signing.SignatureVerifier` (signature first, then the
    per-stream timestamp) before it is decoded; unsigned, badly signed, replayed and stale
    frames are dropped and counted.  ``wall_timestamp`` is the signing clock.
    """

    def __init__(
        self,
        endpoint: Endpoint,
        *,
        sysid: int,
        own_component: int,
        clock: Clock = time.monotonic,
        sleep: Sleep = time.sleep,
        transport_factory: TransportFactory = open_transport,
        signing: SigningConfig | None = None,
        wall_timestamp: Callable[[], int] = wall_clock_timestamp,
    ) -> None:
        self.endpoint = endpoint
        self._clock = clock
        self._sleep = sleep
        self._factory = transport_factory
        self.transport: Transport | None = None
        self.closed = False
        self.tx_frames = 0
        self.tx_dropped = 0

        accept: Callable[[RawFrame], bool] | None = None
        self.verifier: SignatureVerifier | None = None
        if signing is not None:
            self.verifier = SignatureVerifier(
                signing.key,
                now_timestamp=wall_timestamp,
                accept_unsigned=radio_status_only
                if signing.require_signed_telemetry
                else (lambda f: True),
            )
            accept = self.verifier
        self.decoder = FrameDecoder(accept)
        # Encoder only (never decodes): pymavlink signs outgoing frames correctly; we set the
        # timestamp of every frame ourselves (see send).
        self.enc = dialect.MAVLink(None, srcSystem=sysid, srcComponent=own_component)
        self._out_ts: OutgoingTimestamps | None = None
        if signing is not None:
            self._out_ts = OutgoingTimestamps(signing.timestamp_store, wall_timestamp)
            self.enc.signing.secret_key = signing.key.secret
            self.enc.signing.link_id = signing.link_id
            self.enc.signing.sign_outgoing = True
            self.enc.signing.timestamp = self._out_ts.last + 1

    # -- lifetime -------------------------------------------------------------------------

    def check_open(self) -> None:
        if self.closed:
            raise LinkClosed(f"{self.endpoint}: link is closed")

    @property
    def connected(self) -> bool:
        return self.transport is not None and self.transport.connected

    def open(self, timeout_s: float) -> None:
        """Open the transport, retrying (e.g. while SITL starts) until ``timeout_s``."""
        self.check_open()
        deadline = self._clock() + timeout_s
        last_error: LinkError | None = None
        while True:
            remaining = deadline - self._clock()
            try:
                self.transport = self._factory(self.endpoint, max(remaining, 0.1))
                return
            except LinkError as exc:
                last_error = exc
            remaining = deadline - self._clock()
            if remaining <= 0:
                raise LinkTimeout(
                    f"{self.endpoint}: not reachable within {timeout_s:.1f} s: {last_error}"
                )
            self._sleep(min(0.2, remaining))

    def reopen(self, deadline: float, timeout_s: float) -> None:
        """Re-open a dropped transport (a fresh decoder: no half frame survives) by
        ``deadline``; ``timeout_s`` is only for the message."""
        self.decoder.reset()
        last_error: LinkError | None = None
        while self._clock() < deadline:
            try:
                if self.transport is None:
                    self.transport = self._factory(self.endpoint, deadline - self._clock())
                else:
                    self.transport.reconnect(max(deadline - self._clock(), 0.1))
                return
            except LinkError as exc:
                last_error = exc
                self._sleep(min(0.2, max(deadline - self._clock(), 0.0)))
        raise LinkTimeout(f"{self.endpoint}: reconnect failed within {timeout_s} s: {last_error}")

    def close(self) -> None:
        """Close the transport and persist the signing timestamp.  Idempotent."""
        if self.closed:
            return
        self.closed = True
        if self._out_ts is not None:
            self._out_ts.close()
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    # -- bytes ----------------------------------------------------------------------------

    def read(self) -> Frames:
        """Every frame that arrived since the last call, decoded (never blocks)."""
        if self.transport is None:
            return []
        data = self.transport.read_available()
        return self.decoder.feed(data) if data else []

    def wait(self, timeout_s: float) -> None:
        """Wait at most ``timeout_s`` for bytes (a plain sleep while not connected)."""
        if self.transport is None or not self.transport.connected:
            self._sleep(timeout_s)
        else:
            self.transport.wait_readable(timeout_s)

    def send(self, msg: dialect.MAVLink_message) -> bool:
        """Sign, number and write one frame; False (counted) when it could not be queued."""
        if self.transport is None:
            self.tx_dropped += 1
            return False
        if self._out_ts is not None:
            # strictly above the last frame, the wall clock (an idle link must not fall more
            # than a minute behind, or a restarted peer rejects it as a stale new stream) and
            # the newest correctly signed timestamp received (MAVLink signing spec)
            floor = self.verifier.timestamp if self.verifier is not None else 0
            self.enc.signing.timestamp = self._out_ts.next(floor)
        data = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) % 256
        ok = self.transport.write(data)
        if ok:
            self.tx_frames += 1
        else:
            self.tx_dropped += 1
        return ok

    # -- health ---------------------------------------------------------------------------

    def counters(self, **link: int) -> dict[str, int]:
        """Parser counters, then the ``link`` counters of the caller, then the signing ones
        (all monotonically increasing)."""
        out = self.decoder.counters.as_dict()
        out.update(link)
        if self.verifier is not None:
            v = self.verifier.counters
            out.update(
                sig_accepted=v.accepted,
                sig_unsigned=v.unsigned,
                sig_bad=v.bad_signature,
                sig_replayed=v.replayed,
                sig_stale_new_stream=v.stale_new_stream,
            )
        if self._out_ts is not None:
            out.update(sig_ts_saves=self._out_ts.saves, sig_ts_save_errors=self._out_ts.save_errors)
        return out

    def rx_dropped(self) -> int:
        """Received frames dropped as bad: CRC errors, unknown ids, impossible headers,
        undecodable, non-finite or implausible payloads, refused signatures (line noise bytes
        between frames are in ``bytes_discarded``, not here)."""
        c = self.decoder.counters
        return (c.crc_errors + c.unknown_msgid + c.bad_header + c.decode_errors
                + c.rejected_nonfinite + c.rejected_implausible + c.signature_rejected)

    def signing_hint(self) -> str:
        """Why nothing got through, when signing dropped frames (for timeout messages)."""
        if self.verifier is None:
            return ""
        v = self.verifier.counters
        dropped = v.unsigned + v.bad_signature + v.replayed + v.stale_new_stream
        if dropped == 0:
            return ""
        return (
            f"; signing dropped {dropped} frames (unsigned {v.unsigned}, bad signature "
            f"{v.bad_signature}, replayed {v.replayed}, stale {v.stale_new_stream}): is "
            "signing set up on the autopilot with the same key?"
        )
