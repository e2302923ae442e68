# Copyright 2017 Open Source Robotics Foundation, Inc.
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

from pathlib import Path
import subprocess
import sys

import pytest

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
CHECKED = ['orientation_controller', 'test', 'benchmarks', 'setup.py']
EXCLUDED = ['.venv', 'build', 'install', 'log']


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    # ament_flake8 uses its own configuration file (ament_flake8.ini, passed to
    # flake8 with --config): max line length 99, single quotes, google import order.
    # It runs in a process of its own: flake8 forks a pool of workers, and a fork of this
    # process, where earlier tests left DDS threads, can deadlock on a lock one of them held.
    paths = [p for p in CHECKED if (PACKAGE_ROOT / p).exists()]
    result = subprocess.run(
        [sys.executable, '-c', 'import sys; from ament_flake8.main import main; '
         'sys.exit(main(sys.argv[1:]))', *paths, '--exclude', *EXCLUDED],
        cwd=PACKAGE_ROOT, stdin=subprocess.DEVNULL, capture_output=True, text=True,
        timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
