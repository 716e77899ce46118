#!/usr/bin/env python3
"""Check an l2d candump log with the standard Python tools, independently of l2d's codec.

    python3 -m venv /tmp/venv && /tmp/venv/bin/pip install cantools python-can
    /tmp/venv/bin/python vehicle/tools/check_can_log.py vehicle/dbw.dbc run.can.log

1. cantools loads dbw.dbc in strict mode;
2. python-can reads the log (CanutilsLogReader) and replays it onto a virtual bus, paced by
   its timestamps (`--fast` replays without pacing), where a second virtual bus node
   receives every frame;
3. each received frame is decoded by cantools, its checksum (CRC-8/SAE-J1850 over the id,
   low byte first, and bytes 0-6) and its rolling counter (+1 modulo 16 per id) checked
   as dbw.dbc's comment describes them.

Exits non-zero on the first problem.
"""

import sys
import time

import can
import cantools


def crc8_j1850(data):
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    fast = "--fast" in sys.argv
    if len(args) != 2:
        print(__doc__)
        return 2
    dbc_path, log_path = args
    db = cantools.database.load_file(dbc_path, strict=True)
    print(f"cantools: {dbc_path}: {len(db.messages)} messages, nodes "
          f"{[n.name for n in db.nodes]}")
    for m in db.messages:
        print(f"  0x{m.frame_id:03X} {m.name:<14} {m.length} bytes, {m.cycle_time} ms, "
              f"from {m.senders[0]}: {', '.join(s.name for s in m.signals)}")

    sender = can.Bus(interface="virtual", channel="l2d-replay", receive_own_messages=False)
    receiver = can.Bus(interface="virtual", channel="l2d-replay")
    frames = list(can.CanutilsLogReader(log_path))
    t0 = frames[0].timestamp
    wall0 = time.monotonic()
    last_counter = {}
    counts = {}
    errors = 0
    for sent in frames:
        if not fast:
            delay = (sent.timestamp - t0) - (time.monotonic() - wall0)
            if delay > 0:
                time.sleep(delay)
        sender.send(sent)
        msg = receiver.recv(timeout=1.0)
        if msg is None or msg.arbitration_id != sent.arbitration_id or msg.data != sent.data:
            print(f"replay lost or changed a frame: {sent}")
            return 1
        data = bytes(msg.data)
        try:
            m = db.get_message_by_frame_id(msg.arbitration_id)
            values = db.decode_message(msg.arbitration_id, data, decode_choices=True,
                                       allow_truncated=False)
        except Exception as e:  # noqa: BLE001 - report any decoding failure
            print(f"cantools cannot decode {msg}: {e}")
            errors += 1
            continue
        frame_id = msg.arbitration_id
        want = crc8_j1850(bytes([frame_id & 0xFF, frame_id >> 8]) + data[:7])
        if data[7] != want:
            print(f"bad checksum in {msg}: 0x{data[7]:02X}, expected 0x{want:02X}")
            errors += 1
        counter = values["Counter"]
        last = last_counter.get(frame_id)
        if last is not None and counter != (last + 1) % 16:
            print(f"counter {counter} after {last} in {m.name}")
            errors += 1
        last_counter[frame_id] = counter
        counts[m.name] = counts.get(m.name, 0) + 1
    span = frames[-1].timestamp - t0
    print(f"python-can: replayed {len(frames)} frames over {span:.2f} s of log time "
          f"in {time.monotonic() - wall0:.2f} s onto a virtual bus")
    for name, n in sorted(counts.items()):
        print(f"  {name:<14} {n:>7} frames, {n / span if span else 0:6.1f} /s")
    last = frames[-1]
    print(f"last frame: {last.arbitration_id:03X}#{bytes(last.data).hex().upper()} = "
          f"{db.decode_message(last.arbitration_id, bytes(last.data))}")
    sender.shutdown()
    receiver.shutdown()
    if errors:
        print(f"{errors} problems")
        return 1
    print("all frames decode, checksums and counters good")
    return 0


if __name__ == "__main__":
    sys.exit(main())
