"""rmw_zenoh's wire format (ROS 2 Jazzy and later), so that ROS 2 nodes on the same Zenoh router see the
rig's topics with no bridge process of theirs. Pure functions, no zenoh import.

- data key:   `<domain>/<topic without leading slash>/<pkg>::msg::dds_::<Type>_/RIHS01_<sha256>`
- payload:    CDR (little-endian encapsulation header 00 01 00 00), as rosbags serialises it
- attachment: zenoh-ext serialisation of (int64 sequence number, int64 source timestamp ns,
              [u8; 16] source gid) = 8 + 8 bytes little-endian, a length byte 16, the 16 bytes
- liveliness: `@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP>/<enclave>/<namespace>/<node>`
              and, for a publisher, `/<topic>/<type>/<hash>/<qos>`; every `/` inside a name is
              written `%` (so the root namespace and enclave are `%`)
- qos:        `<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
              <liveliness>,<lease s>,<ns>`, each field empty where it is rmw_zenoh's default
              (reliable, volatile, keep-last) so `::,10:,:,:,,` is a default publisher of depth 10.

The gid is 16 bytes of the token's BLAKE2b digest: unique per publisher, as the format asks (rmw_zenoh
itself uses XXH3; receivers only compare gids, they do not recompute them).
"""
from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
GID_SIZE = 16
QOS_DEFAULT_10 = "::,10:,:,:,,"          # reliable, volatile, keep last 10 (rclcpp's default)
QOS_SENSOR_5 = "2::,5:,:,:,,"            # best effort, keep last 5 (rclcpp's SensorDataQoS)
QOS_TF = "::,100:,:,:,,"                 # tf2_ros' TransformBroadcaster
QOS_TF_STATIC = ":1:,1:,:,:,,"           # transient local, depth 1 (StaticTransformBroadcaster)


def mangle(name: str) -> str:
    return name.replace("/", "%")


def data_key(domain: int, topic: str, dds_type: str, type_hash: str) -> str:
    return f"{domain}/{topic.strip('/')}/{dds_type}/{type_hash}"


@dataclass(frozen=True)
class NodeId:
    domain: int
    zid: str             # the Zenoh session's id as rmw_zenoh prints it (hex, most significant first)
    nid: int
    namespace: str       # "/" or "/micron/rig0"
    name: str
    enclave: str = "/"

    def node_token(self) -> str:
        return (f"{ADMIN_SPACE}/{self.domain}/{self.zid}/{self.nid}/{self.nid}/NN/{mangle(self.enclave)}/"
                f"{mangle(self.namespace)}/{self.name}")

    def publisher_token(self, eid: int, topic: str, dds_type: str, type_hash: str, qos: str) -> str:
        return (f"{ADMIN_SPACE}/{self.domain}/{self.zid}/{self.nid}/{eid}/MP/{mangle(self.enclave)}/"
                f"{mangle(self.namespace)}/{self.name}/{mangle(topic)}/{dds_type}/{type_hash}/{qos}")


def gid(token: str) -> bytes:
    return hashlib.blake2b(token.encode(), digest_size=GID_SIZE).digest()


def attachment(sequence: int, source_timestamp_ns: int, source_gid: bytes) -> bytes:
    if len(source_gid) != GID_SIZE:
        raise ValueError(f"a gid has {GID_SIZE} bytes, got {len(source_gid)}")
    return struct.pack("<qqB", sequence, source_timestamp_ns, GID_SIZE) + source_gid


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence, source timestamp ns, gid) of an rmw_zenoh attachment; ValueError when malformed."""
    if len(data) != 8 + 8 + 1 + GID_SIZE or data[16] != GID_SIZE:
        raise ValueError(f"not an rmw_zenoh attachment ({len(data)} bytes)")
    seq, ts = struct.unpack_from("<qq", data)
    return seq, ts, bytes(data[17:])


def parse_token(key: str) -> dict:
    """The fields of a liveliness token (for tests and tools); ValueError when it is not one."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or parts[5] not in ("NN", "MP", "MS", "SS", "SC"):
        raise ValueError(f"not an rmw_zenoh liveliness token: {key}")
    out = {"domain": int(parts[1]), "zid": parts[2], "nid": parts[3], "eid": parts[4], "kind": parts[5],
           "enclave": parts[6].replace("%", "/"), "namespace": parts[7].replace("%", "/"), "node": parts[8]}
    if parts[5] != "NN":
        if len(parts) != 13:
            raise ValueError(f"an entity token has 13 parts, this has {len(parts)}: {key}")
        out.update(topic=parts[9].replace("%", "/"), type=parts[10], hash=parts[11], qos=parts[12])
    return out
