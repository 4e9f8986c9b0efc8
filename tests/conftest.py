"""Each test process works in its own folder: ViZDoom writes ``_vizdoom/`` into the working
directory, and two processes creating it at once crash one of them. Each runs one torch thread: two
xdist workers with two threads each on two cores are slower than one."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # read when torch is first imported, after this file

import pytest  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def own_working_directory(tmp_path_factory):
    previous = os.getcwd()
    os.chdir(tmp_path_factory.mktemp("cwd"))
    yield
    os.chdir(previous)
