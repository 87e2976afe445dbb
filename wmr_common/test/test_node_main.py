"""The nodes' main loop (wmr_common.node_main): a signal stops it, never as an exception."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

# A node process on the shared loop: it serves a timer (proof that callbacks run), then a
# signal stops it; the destroy step still publishes (the context is alive then).
_NODE = textwrap.dedent('''
    import sys
    import rclpy
    from std_msgs.msg import String
    from wmr_common.node_main import init_node_process, spin_until_stopped
    stop = init_node_process(sys.argv)
    node = rclpy.create_node('node_main_test')
    pub = node.create_publisher(String, 'out', 10)
    ticks = []
    def tick():
        ticks.append(1)
        if len(ticks) == 3:
            print('SERVING', flush=True)
    node.create_timer(0.02, tick)
    spin_until_stopped(node, stop, events=sys.argv[1] == 'events')
    pub.publish(String(data='bye'))           # still possible: rclpy's context is up
    print('STOPPED', stop.received, rclpy.ok(), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
''')


@pytest.mark.parametrize('executor', ['single', 'events'])
@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_loop_with_the_context_still_up(ros_domain, executor, signum):
    proc = subprocess.Popen([sys.executable, '-c', _NODE, executor], env=dict(os.environ),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30.0
        line = ''
        while 'SERVING' not in line and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
        assert 'SERVING' in line, proc.stderr.read()
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert f'STOPPED [{int(signum)}] True' in out, out + err
    assert 'Traceback' not in err, err
