#!/usr/bin/env python3
"""Sends a BVH clip as VMC (Performer -> Marionette) over OSC/UDP with python-osc, an OSC
implementation independent of ours, one bundle per frame: /VMC/Ext/OK, /VMC/Ext/T,
/VMC/Ext/Root/Pos and /VMC/Ext/Bone/Pos for every Unity humanoid bone the clip has (local
rotations composed through the BVH joints in between, converted to Unity's left-handed frame).

Usage: send_bvh.py --port PORT --bvh CLIP.bvh [--frames N] [--rate HZ]
Prints the JSON list of the bone names it sent on its last line.
"""
import argparse
import json
import math
import time

from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.udp_client import UDPClient

# Unity HumanBodyBones for the shared clips' two naming schemes (data/motion/README.md).
UNITY = {
    "Hips": "Hips", "LowerBack": "Spine", "lowerback": "Spine", "Spine": "Chest", "Chest": "Chest",
    "Spine1": "UpperChest", "Chest2": "UpperChest", "Neck1": "Neck", "Neck": "Neck", "Head": "Head",
    "LeftShoulder": "LeftShoulder", "LeftArm": "LeftUpperArm", "LeftForeArm": "LeftLowerArm",
    "LeftHand": "LeftHand", "RightShoulder": "RightShoulder", "RightArm": "RightUpperArm",
    "RightForeArm": "RightLowerArm", "RightHand": "RightHand", "LeftUpLeg": "LeftUpperLeg",
    "LeftLeg": "LeftLowerLeg", "LeftFoot": "LeftFoot", "LeftToeBase": "LeftToes",
    "RightUpLeg": "RightUpperLeg", "RightLeg": "RightLowerLeg", "RightFoot": "RightFoot",
    "RightToeBase": "RightToes",
}


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def axis_angle(axis, deg):
    h = math.radians(deg) / 2
    s = math.sin(h)
    v = {"X": (s, 0, 0), "Y": (0, s, 0), "Z": (0, 0, s)}[axis]
    return (v[0], v[1], v[2], math.cos(h))


def parse_bvh(path):
    joints = []  # (name, parent index, offset, channels)
    stack = []
    frames = []
    with open(path) as f:
        tokens = f.read().split()
    i = 0
    pending = None
    while i < len(tokens):
        t = tokens[i]
        if t in ("ROOT", "JOINT"):
            pending = tokens[i + 1]
            i += 2
        elif t == "End":
            pending = None
            depth = 0
            while True:
                i += 1
                if tokens[i] == "{":
                    depth += 1
                elif tokens[i] == "}":
                    depth -= 1
                    if depth == 0:
                        i += 1
                        break
        elif t == "{":
            joints.append([pending, stack[-1] if stack else -1, (0.0, 0.0, 0.0), []])
            stack.append(len(joints) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            joints[stack[-1]][2] = tuple(float(x) for x in tokens[i + 1:i + 4])
            i += 4
        elif t == "CHANNELS":
            n = int(tokens[i + 1])
            joints[stack[-1]][3] = tokens[i + 2:i + 2 + n]
            i += 2 + n
        elif t == "MOTION":
            n = int(tokens[i + 2])
            i += 6  # MOTION Frames: N Frame Time: dt
            width = sum(len(j[3]) for j in joints)
            for _ in range(n):
                frames.append([float(x) for x in tokens[i:i + width]])
                i += width
            break
        else:
            i += 1
    return joints, frames


def to_unity_q(q):
    # Right-handed (BVH) -> Unity's left-handed frame: mirror z.
    return (-q[0], -q[1], q[2], q[3])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--bvh", required=True)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--rate", type=float, default=120.0)
    args = ap.parse_args()
    joints, frames = parse_bvh(args.bvh)
    client = UDPClient(args.host, args.port)
    mapped = [j[0] in UNITY for j in joints]
    sent = set()
    for k, values in enumerate(frames[: args.frames]):
        local = []
        col = 0
        root_pos = (0.0, 0.0, 0.0)
        for j in joints:
            q = (0.0, 0.0, 0.0, 1.0)
            pos = list(j[2])
            for ch in j[3]:
                v = values[col]
                col += 1
                if ch.endswith("position"):
                    pos["XYZ".index(ch[0])] = v
                else:
                    q = qmul(q, axis_angle(ch[0], v))
            if j[1] == -1:
                root_pos = tuple(pos)
            local.append(q)
        b = OscBundleBuilder(IMMEDIATELY)

        def msg(addr, *vals):
            m = OscMessageBuilder(address=addr)
            for v in vals:
                m.add_arg(v)
            b.add_content(m.build())

        msg("/VMC/Ext/OK", 1)
        msg("/VMC/Ext/T", float(k / args.rate))
        msg("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        for idx, j in enumerate(joints):
            if not mapped[idx]:
                continue
            # Compose the local rotations of unmapped joints between this bone and its mapped
            # ancestor, so the hierarchy's globals stay right.
            q = local[idx]
            p = j[1]
            while p != -1 and not mapped[p]:
                q = qmul(local[p], q)
                p = joints[p][1]
            off = root_pos if j[1] == -1 else j[2]
            u = to_unity_q(q)
            msg("/VMC/Ext/Bone/Pos", UNITY[j[0]], off[0] * 0.01, off[1] * 0.01, -off[2] * 0.01,
                u[0], u[1], u[2], u[3])
            sent.add(UNITY[j[0]])
        client.send(b.build())
        time.sleep(1.0 / args.rate)
    print(json.dumps(sorted(sent)))


if __name__ == "__main__":
    main()
