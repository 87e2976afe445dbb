#!/usr/bin/env python3
"""Benchmark: recorder throughput and CPU against writing straight through the mcap library.

For small messages (wmr_interfaces/TriggerEvent, ~130 B) and large ones (std_msgs/
UInt8MultiArray with 256 KiB) the same serialised payloads are written

1. straight through ``mcap.writer.Writer`` (uncompressed 1 MiB chunks, as the bag writer),
2. through :class:`wmr_bag.writer.BagWriter` (no ROS graph), as is and with ``exact_cdr``
   (each payload measured by :mod:`wmr_bag.cdrlen`, the controller's path),
3. by ``bag.py record`` (a subprocess, raw subscriptions) from a publisher in this process
   over Fast DDS on localhost, paced at a ladder of rates for 1 s each (one topic per step).

Printed per case: messages/s and MB/s (for the recorder: as received, over the span of the
recorded log times), CPU milliseconds per 1000 messages and CPU load (CPU time / wall time)
of the writing process, and for the recorder how many published messages reached the bag;
the highest rate with everything received is the recorder's sustained throughput.

Run:  .venv/bin/python test/bench/bench_recorder.py [--small N] [--large N] [--small-rates ...]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
BAG_PY = ROOT / 'bringup_scripts' / 'bag.py'


def _proc_cpu(pid: int) -> float:
    """User + system CPU seconds of a process (Linux /proc)."""
    fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _payloads():
    from rclpy.serialization import serialize_message
    from std_msgs.msg import UInt8MultiArray
    from wmr_interfaces.msg import TriggerEvent
    event = TriggerEvent(index=7, time=1.25, reason='trigger', h_cbf=0.2)
    big = UInt8MultiArray(data=bytes(range(256)) * 1024)
    return {
        'small': ('wmr_interfaces/msg/TriggerEvent', TriggerEvent, serialize_message(event)),
        'large': ('std_msgs/msg/UInt8MultiArray', UInt8MultiArray, serialize_message(big)),
    }


def bench_mcap(path: pathlib.Path, msgtype: str, payload: bytes, count: int) -> dict:
    from mcap.writer import CompressionType, Writer
    from wmr_bag import msgdefs
    wall, cpu = time.perf_counter(), time.process_time()
    with open(path, 'wb') as stream:
        writer = Writer(stream, compression=CompressionType.NONE)
        writer.start(profile='ros2', library='bench')
        schema = writer.register_schema(msgtype, 'ros2msg', msgdefs.full_text(msgtype).encode())
        channel = writer.register_channel('/bench', 'cdr', schema,
                                          {'offered_qos_profiles': ''})
        stamp = time.time_ns()
        for k in range(count):
            writer.add_message(channel, stamp + k, payload, stamp + k)
        writer.finish()
    return _result(count, len(payload), time.perf_counter() - wall, time.process_time() - cpu)


def bench_bagwriter(path: pathlib.Path, msgtype: str, payload: bytes, count: int,
                    exact: bool = False) -> dict:
    """Write through BagWriter; ``exact``: measure each payload (the controller's path)."""
    from wmr_bag.writer import BagWriter
    wall, cpu = time.perf_counter(), time.process_time()
    with BagWriter(path, exact_cdr=exact) as writer:
        writer.add_topic('/bench', msgtype)
        stamp = time.time_ns()
        for k in range(count):
            writer.write('/bench', payload, stamp + k)
    return _result(count, len(payload), time.perf_counter() - wall, time.process_time() - cpu)


def bench_recorder(path: pathlib.Path, msg_class, payload: bytes, rates: list[float],
                   seconds: float = 1.0) -> list[tuple[float, dict]]:
    """Publish at each rate of a ladder for ``seconds`` (own topic per step), record them."""
    import rclpy
    from rclpy.qos import QoSProfile
    from wmr_bag.reader import BagReader
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_publisher', context=context)
    pubs = [node.create_publisher(msg_class, f'/bench_{k}', QoSProfile(depth=1000))
            for k in range(len(rates))]
    proc = subprocess.Popen([sys.executable, str(BAG_PY), 'record', '-o', str(path), '-e',
                             '/bench_.*', '--discovery-period', '0.1'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    steps = []
    try:
        deadline = time.monotonic() + 30.0
        while (not all(p.get_subscription_count() for p in pubs)
               and time.monotonic() < deadline):
            time.sleep(0.02)
        if not all(p.get_subscription_count() for p in pubs):
            raise RuntimeError('the recorder did not subscribe')
        time.sleep(0.5)
        for pub, rate in zip(pubs, rates):
            count = int(rate * seconds)
            cpu0, wall0 = _proc_cpu(proc.pid), time.perf_counter()
            for k in range(count):
                target = wall0 + k / rate
                while True:
                    ahead = target - time.perf_counter()
                    if ahead <= 0.0:
                        break
                    time.sleep(ahead if ahead > 0.0005 else 0.0)
                pub.publish(payload)
            time.sleep(0.3)                                     # let the recorder drain
            steps.append((rate, count, _proc_cpu(proc.pid) - cpu0,
                          time.perf_counter() - wall0))
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    reader = BagReader(path)
    stamps: dict[str, list[int]] = {}
    for message in reader.messages():
        stamps.setdefault(message.topic, []).append(message.log_time)
    out = []
    for k, (rate, count, cpu, wall) in enumerate(steps):
        got = stamps.get(f'/bench_{k}', [])
        span = (got[-1] - got[0]) * 1e-9 if len(got) > 1 else float('nan')
        result = _result(len(got), len(payload), span, cpu)
        result['received'] = f'{len(got)}/{count}'
        result['cpu_load'] = cpu / wall
        out.append((rate, result))
    return out


def _result(count: int, size: int, wall: float, cpu: float) -> dict:
    return {'msgs_per_s': count / wall if wall > 0 else float('nan'),
            'mb_per_s': count * size / wall / 1e6 if wall > 0 else float('nan'),
            'cpu_ms_per_1000': 1e6 * cpu / max(count, 1),
            'cpu_load': cpu / wall if wall > 0 else float('nan'), 'received': f'{count}/{count}'}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--small', type=int, default=20000,
                        help='small messages for the direct writers')
    parser.add_argument('--large', type=int, default=300,
                        help='large messages for the direct writers')
    parser.add_argument('--small-rates', type=float, nargs='+',
                        default=[1000, 2000, 4000, 8000, 16000],
                        help='publish rates [msg/s] tried for the recorder, 1 s each')
    parser.add_argument('--large-rates', type=float, nargs='+',
                        default=[50, 100, 200, 400, 800],
                        help='publish rates [msg/s] of large messages tried for the recorder')
    options = parser.parse_args()
    from wmr_common.ros_isolation import script_environ
    _, lease = script_environ(os.environ)
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench_recorder_') as tmp:
        tmp = pathlib.Path(tmp)
        for size, (msgtype, msg_class, payload) in _payloads().items():
            count = options.small if size == 'small' else options.large
            cases = [
                ('mcap library', lambda: bench_mcap(tmp / f'{size}.mcap', msgtype, payload,
                                                    count)),
                ('BagWriter', lambda: bench_bagwriter(tmp / f'{size}_writer', msgtype, payload,
                                                      count)),
                ('BagWriter exact', lambda: bench_bagwriter(tmp / f'{size}_exact', msgtype,
                                                            payload, count, exact=True)),
            ]
            for name, case in cases:
                rows.append((size, len(payload), name, case()))
            rates = options.small_rates if size == 'small' else options.large_rates
            for rate, result in bench_recorder(tmp / f'{size}_rec', msg_class, payload, rates):
                rows.append((size, len(payload), f'record @{rate:g}/s', result))
    if lease is not None:
        lease.release()
    print(f"{'messages':<8} {'bytes':>7}  {'writer':<15} {'msgs/s':>9} {'MB/s':>8} "
          f"{'CPU ms/1000':>11} {'CPU load':>8} {'received':>12}")
    for size, nbytes, name, r in rows:
        print(f"{size:<8} {nbytes:>7}  {name:<15} {r['msgs_per_s']:>9.0f} {r['mb_per_s']:>8.1f} "
              f"{r['cpu_ms_per_1000']:>11.1f} {r['cpu_load']:>8.2f} {r['received']:>12}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
