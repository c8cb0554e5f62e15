"""tests/conftest.py's ``gym_free`` marker, which .ci/run's second venv skips: only files whose
every import cannot depend on Gymnasium get it."""
import subprocess
import sys

import pytest

from conftest import gym_free

_FREE = [
    "import numpy as np\nfrom envs.core.so3 import exp_so3\n",
    "from envs import make_config, Config\nimport math\n",
    "def test_x():\n    from envs.core.batch import BatchSim\n    from scipy import linalg\n",
]
_NOT_FREE = [
    "import gymnasium\n",
    "def test_x():\n    from gymnasium.utils import seeding\n",
    "from envs import rigid_body_sync_v0\n",
    "import envs.rigid_body_sync\n",
    "from training.train import main\n",
    "import subprocess\n",
    "from importlib import import_module\n",
    "def test_x():\n    exec('import gymnasium')\n",
    "def test_x():\n    __import__('pettingzoo')\n",
    "from .helpers import thing\n",
    "import pytest\ngym = pytest.importorskip('gymnasium')\n",
    "import envs.core\ndef test_x():\n    envs.rigid_body_sync_v0.parallel_env()\n",
    "import os\ndef test_x():\n    os.system('python -c 1')\n",
    "import os\ndef test_x():\n    os.execv('/bin/true', [])\n",
]


@pytest.mark.parametrize("source", _FREE + _NOT_FREE)
def test_only_files_importing_nothing_gymnasium_can_change_are_gym_free(tmp_path, source):
    path = tmp_path / "test_probe.py"
    path.write_text(source)
    assert gym_free(str(path)) == (source in _FREE)


def test_the_gym_free_files_of_this_suite_import_without_gymnasium_or_pettingzoo():
    import pathlib

    here = pathlib.Path(__file__).parent
    free = sorted(p.stem for p in here.glob("test_*.py") if gym_free(str(p)))
    assert len(free) >= 5  # the array core's test files
    probe = ("import sys\n"
             "for m in ('gymnasium', 'pettingzoo', 'supersuit', 'stable_baselines3', 'ray'):\n"
             "    sys.modules[m] = None  # an import of it raises ImportError\n"
             f"sys.path.insert(0, {str(here)!r})\n"
             f"for name in {free!r}:\n"
             "    __import__(name)\n")
    subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True)
