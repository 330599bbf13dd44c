"""The shared node skeleton: open a session, declare, decode, hand messages to the core, publish,
heartbeat, count and log rejected messages, stop cleanly.

A node named after a service of the graph (configs/services.yaml) may declare only the keys the graph
lists for it: a subscription, publisher, queryable, query or liveliness declaration outside its lists
raises GraphError, so the graph cannot drift from the code. A node of another name (a test's probe) is
not checked.

Zenoh delivers samples on its own threads; the node only decodes there (so validation happens at the
edge) and queues the message. Every handler runs on the node's main thread, in arrival order, so the
cores never see concurrency. Stop is an event like any other: SIGTERM or SIGINT ends the loop, then
everything declared is undeclared and the session closed (a live subscriber can otherwise hang the
interpreter at exit).
"""
from __future__ import annotations

import logging
import os
import queue
import signal
import threading
import time
from collections import Counter
from typing import Any, Callable

import zenoh

import protocol
from protocol import graph
from protocol import keys as K
from protocol import messages as m
from protocol.codec import DecodeError, Message
from services import zconfig
from services.security.credentials import IDENTITIES, identity_of

log = logging.getLogger("micron")

Handler = Callable[[Message], None]


class _Stop:
    """Queued to wake the loop when stopping."""


class Node:
    def __init__(self, name: str, *, ns: str | None = None, connect: str | None = None,
                 heartbeat_s: float = 1.0, identity: str | None = None):
        self.name = name
        self.ns = ns or K.namespace()
        self.started = time.monotonic()
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()   # C-implemented: ~2 us less a message
        self.stop_event = threading.Event()
        self.rejected: Counter = Counter()
        self.last_error = ""
        self.stats: dict[str, Any] = {}
        self._declared: list[Any] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._handlers: dict[str, Handler] = {}
        # rel -> a handler in this process that is given each message published on rel as well, decoded
        # from the same bytes (a node hosted in another's process: services/device/node.py)
        self.loopback: dict[str, Handler] = {}
        self._heartbeat_s = heartbeat_s
        self._signalled = False
        try:
            self.decl: graph.ServiceDecl | None = graph.find(name)
        except KeyError:
            self.decl = None
        # a service runs as its own identity (services/security/credentials.py), a test's probe as the caller's
        ident = identity_of(name)
        self.identity = identity or (ident if ident in IDENTITIES else zconfig.default_identity())
        self.session = zconfig.open_client(connect, self.identity)
        # withdrawn by Zenoh the moment this process or its link dies: what supervision watches
        self.liveliness_token(f"alive/{name}")
        self._hb_thread = threading.Thread(target=self._heartbeat_loop, name=f"{name}-heartbeat", daemon=True)

    # ------------------------------------------------------------ declarations
    def key(self, rel: str) -> str:
        return K.key(rel, self.ns)

    def check(self, kind: str, rel: str) -> None:
        """Refuse a declaration the graph does not list for this service (kind: one of graph.KINDS)."""
        if self.decl is not None and not self.decl.allows(kind, rel):
            raise graph.GraphError(f"{self.name} declares {kind} {rel!r}, which {graph.GRAPH_FILE.name} does not "
                                   f"list for it (its {kind}: {', '.join(getattr(self.decl, kind)) or 'none'})")

    def check_truth(self, rel: str) -> None:
        """Refuse a subscription that would hear simulator truth (any expression that meets a truth
        key, `**` included) unless this node is scoring's (allow_truth)."""
        if graph.intersects(rel, f"{K.TRUTH_PREFIX}/**") and not getattr(self, "allow_truth", False):
            raise PermissionError(f"{self.name}: services may not subscribe to simulator truth ({rel})")

    def subscribe(self, rel: str, handler: Handler, cls: type[Message] | None = None,
                  droppable: Callable[[Message], int | None] | None = None, keep_ns: int = 0,
                  superseded: Handler | None = None) -> None:
        """Decode samples on `rel` as `cls` (default: the key table's class) and queue them.

        droppable: the stamp (ns) of a message a node that fell behind may drop, or None. Such a message is
        dropped unhandled when, by its turn, the last droppable one on `rel` to arrive is stamped more
        than keep_ns after it: a node starved of CPU then works on the recent past, not a growing backlog
        (a real-time controller's poses). Each drop is counted in stats["superseded"] and given to
        `superseded` instead, for the bookkeeping that must see every message."""
        self.check_truth(rel)
        self.check("subscribes", rel)
        full = self.key(rel)
        cls = cls or K.spec_for(rel, self.ns).msg
        # the stamp of the last droppable message to arrive (not the largest: a reset sends the clock back);
        # written on this subscription's zenoh thread only
        latest = [0]

        def unless_behind(stamp_ns: int) -> Handler:
            def handle(msg: Message) -> None:
                if latest[0] - stamp_ns <= keep_ns:
                    handler(msg)
                    return
                counts = self.stats.setdefault("superseded", {})
                counts[rel] = counts.get(rel, 0) + 1
                if superseded is not None:
                    superseded(msg)
            return handle

        def on_sample(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            try:
                msg = protocol.decode(sample.payload.to_bytes(), cls, k)
            except DecodeError as exc:
                self.reject(k, exc)
                return
            stamp_ns = droppable(msg) if droppable is not None else None
            if stamp_ns is None:
                self.inbox.put((k, msg, handler))
            else:
                latest[0] = stamp_ns
                self.inbox.put((k, msg, unless_behind(stamp_ns)))

        self._declared.append(self.session.declare_subscriber(full, on_sample))

    def queryable(self, rel: str, handler: Callable[[Message], Message], cls: type[Message] | None = None) -> None:
        """Answer queries on `rel`: the payload is decoded as `cls`, the handler's message is the reply."""
        self.check("serves", rel)
        full = self.key(rel)
        cls = cls or K.spec_for(rel, self.ns).msg

        def on_query(query: zenoh.Query) -> None:
            k = str(query.key_expr)
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                msg = protocol.decode(payload, cls, k)
            except DecodeError as exc:
                self.reject(k, exc)
                query.reply_err(str(exc).encode())
                return
            self.inbox.put((k, (query, msg), handler))

        self._declared.append(self.session.declare_queryable(full, on_query))

    def liveliness_token(self, rel: str) -> None:
        self.check("liveliness", rel)
        self._declared.append(self.session.liveliness().declare_token(self.key(rel)))

    def watch_liveliness(self, rel: str, callback: Callable[[zenoh.Sample], None], history: bool = True) -> None:
        """Liveliness samples of the tokens under `rel`, on zenoh's thread (the callback only records)."""
        self.check("watches", rel)
        self._declared.append(self.session.liveliness().declare_subscriber(self.key(rel), callback, history=history))

    def subscribe_raw(self, rel: str, callback: Callable[[zenoh.Sample], None], *, keep: bool = True,
                      direct: bool = False) -> zenoh.Subscriber:
        """Undecoded samples on zenoh's thread, for a node that handles payloads itself (the recorder, the
        bridges). With keep=False the caller undeclares it (a subscription held only while watched).
        zenoh-python runs each subscription's callback on a thread of its own, so samples of two
        subscriptions may be handled out of their arrival order; direct=True runs the callback on
        zenoh's network thread instead, in arrival order across every direct subscription (it must
        be quick: it holds up the link)."""
        self.check_truth(rel)
        self.check("subscribes", rel)
        handler = zenoh.handlers.Callback(callback, indirect=False) if direct else callback
        sub = self.session.declare_subscriber(self.key(rel), handler)
        if keep:
            self._declared.append(sub)
        return sub

    def query(self, rel: str, payload: bytes, timeout_s: float):
        """The replies to a query on `rel` (an iterator of zenoh replies)."""
        self.check("queries", rel)
        return self.session.get(self.key(rel), payload=payload, timeout=timeout_s)

    def publish(self, rel: str, msg: Message) -> None:
        pub = self._publishers.get(rel)
        if pub is None:
            self.check("publishes", rel)
            # Block rather than drop when the link is congested (zenoh's default drops): a lost frame
            # or goal would stall lockstep and silently thin a recording. Big frames are what congest.
            pub = self._publishers[rel] = self.session.declare_publisher(
                self.key(rel), congestion_control=zenoh.CongestionControl.BLOCK)
            self._declared.append(pub)
        payload = msg.encode()
        pub.put(payload)
        local = self.loopback.get(rel)
        if local is not None:
            local(protocol.decode(payload, type(msg), self.key(rel)))

    # ------------------------------------------------------------ rejection
    def reject(self, key: str, exc: Exception) -> None:
        self.rejected[key] += 1
        self.last_error = str(exc)
        n = self.rejected[key]
        if n <= 5 or n % 100 == 0:  # keep the log readable under a flood
            log.warning("%s: %s (rejected on this key: %d)", self.name, exc, n)

    # ------------------------------------------------------------ loop
    def next_event(self, timeout_s: float | None) -> tuple[str, Any, Handler] | None:
        try:
            item = self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            return None
        return None if item is _Stop else item

    def dispatch(self, item: tuple[str, Any, Handler]) -> None:
        k, payload, handler = item
        try:
            if isinstance(payload, tuple):  # a query
                query, msg = payload
                try:
                    reply = handler(msg)
                    query.reply(k, reply.encode())
                except Exception as exc:  # a failed request is answered, never left hanging
                    log.exception("%s: request on %s failed", self.name, k)
                    query.reply_err(str(exc).encode())
                finally:
                    query.drop()
            else:
                handler(payload)
        except Exception as exc:
            # A handler that raises on a message it accepted is a bug; count it and keep serving.
            self.stats["handler_errors"] = self.stats.get("handler_errors", 0) + 1
            self.last_error = f"{k}: {type(exc).__name__}: {exc}"
            log.exception("%s: handler for %s failed", self.name, k)

    def run(self, on_idle: Callable[[], None] | None = None, idle_s: float = 0.1) -> None:
        """Serve until stopped: dispatch queued messages; call on_idle when nothing came for idle_s."""
        self.install_signal_handlers()
        self.start()
        while not self.stop_event.is_set():
            item = self.next_event(idle_s)
            if item is not None:
                self.dispatch(item)
            elif on_idle is not None and not self.stop_event.is_set():
                on_idle()

    def start(self) -> None:
        if not self._hb_thread.is_alive():
            self._hb_thread.start()
            self.beat()

    def stop(self, *_: Any) -> None:
        self.stop_event.set()
        self.inbox.put(_Stop)

    def _on_signal(self, *_: Any) -> None:
        # A signal handler runs between two bytecodes of the main thread, which may hold the very
        # lock Event.set or Queue.put needs: it only raises a flag, and the heartbeat thread stops
        # the node (the main thread's waits all have timeouts, so it notices within one).
        self._signalled = True

    def install_signal_handlers(self) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._on_signal)
            signal.signal(signal.SIGINT, self._on_signal)

    def close(self) -> None:
        self.stop_event.set()
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # already gone with the session
                pass
        self._declared.clear()
        self._publishers.clear()
        try:
            self.session.close()
        except Exception:
            pass

    # ------------------------------------------------------------ liveness
    def beat(self) -> None:
        self.publish(f"{self.name}/heartbeat", m.Heartbeat(
            service=self.name, pid=os.getpid(), version=protocol.__version__,
            uptime_s=time.monotonic() - self.started, wall_ns=time.time_ns(),
            rejected=sum(self.rejected.values())))
        self.publish(f"{self.name}/status", m.ServiceStatus(
            service=self.name, rejected_by_key=dict(self.rejected), last_error=self.last_error,
            stats=dict(self.stats)))

    def _heartbeat_loop(self) -> None:
        elapsed = 0.0
        while not self.stop_event.wait(0.05):
            if self._signalled:
                self.stop()
                return
            elapsed += 0.05
            if elapsed >= self._heartbeat_s:
                elapsed = 0.0
                try:
                    self.beat()
                except Exception:  # the session is closing
                    return


def serve(node: Node, body: Callable[[Node], None]) -> int:
    """Run a node's body and always close it; the exit code for `micron service`."""
    try:
        body(node)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.close()
