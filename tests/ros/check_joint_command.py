#!/usr/bin/python3
"""Checks what arrives on a Baxter joint command topic, independently of the project's code.

Subscribes with rospy (Debian's ROS 1) as a generic subscriber, so the publisher's
connection header is taken as it comes, and decodes each message by hand from the TCPROS
bytes of baxter_core_msgs/JointCommand: int32 mode, float64[] command, string[] names.

Prints one JSON object (type, md5sum, counts, modes, names, rate) and exits 0 when every
check passed, 1 otherwise (the failures are listed under "errors").
"""

import argparse
import json
import math
import struct
import sys
import threading
import time

import rospy

EXPECTED_TYPE = "baxter_core_msgs/JointCommand"
EXPECTED_MD5 = "19bfec8434dd568ab3c633d187c36f2e"
JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")


def decode(buf):
    """(mode, command, names) from the serialized message body."""
    off = 0
    (mode,) = struct.unpack_from("<i", buf, off)
    off += 4
    (n,) = struct.unpack_from("<I", buf, off)
    off += 4
    command = list(struct.unpack_from("<%dd" % n, buf, off))
    off += 8 * n
    (m,) = struct.unpack_from("<I", buf, off)
    off += 4
    names = []
    for _ in range(m):
        (length,) = struct.unpack_from("<I", buf, off)
        off += 4
        names.append(bytes(buf[off:off + length]).decode("utf-8"))
        off += length
    if off != len(buf):
        raise ValueError("%d bytes left after the last field" % (len(buf) - off))
    return mode, command, names


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--side", choices=("left", "right"), default="left")
    parser.add_argument("--count", type=int, default=200, help="messages to check")
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds")
    parser.add_argument("--mode", type=int, default=1, help="expected mode (1 = POSITION_MODE)")
    args = parser.parse_args()

    topic = "/robot/limb/%s/joint_command" % args.side
    want_names = ["%s_%s" % (args.side, j) for j in JOINTS]
    lock = threading.Lock()
    seen = {"messages": 0, "headers": [], "modes": set(), "names": None, "times": [],
            "errors": []}
    done = threading.Event()

    def on_message(msg):
        with lock:
            if seen["messages"] >= args.count:
                return
            seen["messages"] += 1
            seen["times"].append(time.monotonic())
            header = getattr(msg, "_connection_header", {}) or {}
            key = (header.get("type"), header.get("md5sum"))
            if key not in seen["headers"]:
                seen["headers"].append(key)
            try:
                mode, command, names = decode(msg._buff)
            except (struct.error, ValueError, UnicodeDecodeError) as e:
                seen["errors"].append("message %d does not decode: %s" % (seen["messages"], e))
                return
            seen["modes"].add(mode)
            if seen["names"] is None:
                seen["names"] = names
            if names != want_names:
                seen["errors"].append("message %d names %s" % (seen["messages"], names))
            if len(command) != len(names):
                seen["errors"].append(
                    "message %d has %d values for %d names" % (seen["messages"], len(command),
                                                               len(names)))
            if not all(math.isfinite(v) for v in command):
                seen["errors"].append("message %d has a non-finite value" % seen["messages"])
            if seen["messages"] >= args.count:
                done.set()

    rospy.init_node("check_joint_command", anonymous=True, disable_signals=True)
    sub = rospy.Subscriber(topic, rospy.AnyMsg, on_message, queue_size=1000, tcp_nodelay=True)
    done.wait(args.timeout)
    sub.unregister()

    with lock:
        errors = list(seen["errors"])
        if seen["messages"] < args.count:
            errors.append("only %d of %d messages within %.1f s" % (seen["messages"], args.count,
                                                                    args.timeout))
        for (t, md5) in seen["headers"]:
            if t != EXPECTED_TYPE:
                errors.append("connection header type %r, expected %r" % (t, EXPECTED_TYPE))
            if md5 != EXPECTED_MD5:
                errors.append("connection header md5sum %r, expected %r" % (md5, EXPECTED_MD5))
        if seen["modes"] and seen["modes"] != {args.mode}:
            errors.append("modes %s, expected only %d" % (sorted(seen["modes"]), args.mode))
        times = seen["times"]
        rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0
        gaps = [b - a for a, b in zip(times, times[1:])]
        report = {
            "topic": topic,
            "messages": seen["messages"],
            "headers": [{"type": t, "md5sum": m} for (t, m) in seen["headers"]],
            "modes": sorted(seen["modes"]),
            "names": seen["names"],
            "rate_hz": rate,
            "max_gap_ms": max(gaps) * 1e3 if gaps else 0.0,
            "p99_gap_ms": sorted(gaps)[(len(gaps) - 1) * 99 // 100] * 1e3 if gaps else 0.0,
            "errors": errors[:20],
        }
    print(json.dumps(report))
    sys.stdout.flush()
    return 0 if not errors else 1


if __name__ == "__main__":
    sys.exit(main())
