import importlib.util
import pathlib

import pytest

from wmr_common.testing import rclpy_context, ros_domain  # noqa: F401

BAG_PY = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'bag.py'


@pytest.fixture(scope='session')
def bag_main():
    """``bag.py``'s ``main(argv)`` in this process, returning its exit code.

    For the subcommands that start no node (info, plot, recover and every parser's --help and
    usage errors): a Python process costs about 1 s of CPU to start, and the commands are run
    as processes elsewhere. argparse's exits (usage errors, --help) come back as their code.
    """
    spec = importlib.util.spec_from_file_location('bag_script', BAG_PY)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)

    def run(argv):
        try:
            return script.main([str(a) for a in argv])
        except SystemExit as done:
            return done.code
    return run
