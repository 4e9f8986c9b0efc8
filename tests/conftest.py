"""Each test process works in its own folder: ViZDoom writes ``_vizdoom/`` into the working
directory, and two processes creating it at once crash one of them."""

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def own_working_directory(tmp_path_factory):
    previous = os.getcwd()
    os.chdir(tmp_path_factory.mktemp("cwd"))
    yield
    os.chdir(previous)
