"""rosio: bounded teardown (a node whose middleware teardown deadlocks still exits, with a line)."""
import os
import subprocess
import sys
import time

SCRIPT = '''
import sys, time
from gnss_ins_ekf import rosio
def body():
    try:
        if sys.argv[1] == 'raise':
            raise RuntimeError('boom')
    finally:
        with rosio.bounded_teardown('demo_node', 'destroying the node', timeout_s=float(sys.argv[2])):
            time.sleep(float(sys.argv[3]))
    print('returned')
body()
'''


def run(*args):
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, '-c', SCRIPT, *args], capture_output=True, text=True, timeout=120,
                       env=os.environ)
    return r, time.monotonic() - t0


def test_a_teardown_that_does_not_return_ends_the_process_with_one_line():
    r, wall = run('ok', '0.5', '100')
    assert r.returncode == 0 and wall < 60, (r.returncode, wall)
    assert r.stderr.strip().splitlines()[-1].startswith(
        'demo_node: warning: destroying the node did not return within 0.5 s'), r.stderr
    assert 'returned' not in r.stdout
    # an exception on its way out: status 1
    r, _ = run('raise', '0.5', '100')
    assert r.returncode == 1 and 'exiting with status 1' in r.stderr, r.stderr


def test_a_teardown_that_returns_in_time_changes_nothing():
    r, _ = run('ok', '30', '0.05')
    assert r.returncode == 0 and r.stdout.strip() == 'returned' and 'warning' not in r.stderr, r.stderr
    r, _ = run('raise', '30', '0.05')
    assert r.returncode == 1 and 'RuntimeError: boom' in r.stderr and 'warning' not in r.stderr
