"""Install the package with the lowest versions it declares, in a throwaway venv, and smoke it.

The lower bounds are read from ``pyproject.toml`` (``name>=X`` becomes the pin ``name==X``), so
the check follows the declared ranges as they change. torch is the exception: it keeps the
version of ``constraints-dev.txt``, and the venv reuses the torch of the Python running this
script (linked into the venv, so nothing of torch is downloaded) unless ``--download-torch``.
Everything else comes from the package index. The package is installed from the repository
with ``pip install .`` (not editable, no extras: no matplotlib), and a smoke check runs from
outside the repository against that installed copy:

- ``torchrl_udac/RiskyPointMass-v0`` and ``torchrl_udac/RiskyAnt-v0`` through ``make_env``, a few
  steps each;
- a tiny dataset written with ``write_minari_dataset`` and read back with ``load_minari_buffer``;
- the shipped Risky PointMass build installed and loaded (so the package data came along);
- a batched evaluation of a few episodes.

It prints the installed versions and each check, and exits non-zero when the install or a check
fails.

Usage::

    python benchmarks/lowest_versions.py [--keep] [--download-torch]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import venv
from pathlib import Path

import tomllib

REPO = Path(__file__).resolve().parents[1]
#: Distributions whose versions the smoke check prints.
SHOWN = ("torch", "torchrl", "tensordict", "numpy", "gymnasium", "mujoco", "minari", "h5py")

SMOKE = r"""
import importlib.metadata, tempfile
import numpy as np, torch
import torchrl_udac
from torchrl_udac.data import (collect_episodes, install_shipped_dataset, load_minari_buffer,
                               shipped_provenance, spaces_from_env, write_minari_dataset)
from torchrl_udac.envs import RISKY_ANT_ID, RISKY_POINTMASS_ID, make_env
from torchrl_udac.evaluation import evaluate_policy, make_evaluation_env
from tensordict.nn import TensorDictModule

print("package:", torchrl_udac.__file__)
for name in SHOWN:
    print(f"  {name}=={importlib.metadata.version(name)}")
pm = make_env(RISKY_POINTMASS_ID, seed=0)
td = pm.rollout(5)
print("RiskyPointMass: 5 steps, rewards", [round(r, 3) for r in td["next", "reward"].flatten().tolist()])
ant = make_env(RISKY_ANT_ID, seed=0)
td = ant.rollout(3)
print("RiskyAnt: 3 steps, observation", tuple(td["observation"].shape[1:]),
      "risky", td["next", "risky"].flatten().tolist())
root = tempfile.mkdtemp()
obs_space, act_space = spaces_from_env(pm)
write_minari_dataset("smoke/tiny-v0", collect_episodes(pm, None, num_episodes=2, seed=0),
                     observation_space=obs_space, action_space=act_space,
                     env_id=RISKY_POINTMASS_ID, root=root)
buffer = load_minari_buffer("smoke/tiny-v0", root=root, batch_size=4)
print("tiny dataset:", len(buffer), "transitions, a batch of", buffer.sample().batch_size[0])
dataset_id = install_shipped_dataset("riskypointmass", root)
buffer = load_minari_buffer(dataset_id, root=root)
print("shipped dataset:", len(buffer), "transitions, digest",
      shipped_provenance("riskypointmass")["data_sha256"][:16])
policy = TensorDictModule(lambda o: (0.1 - o[..., :2]).clamp(-0.1, 0.1), ["observation"], ["action"])
result = evaluate_policy(make_evaluation_env(RISKY_POINTMASS_ID, num_episodes=4), policy,
                         num_episodes=4, seed=0)
print("batched evaluation:", {k: round(v, 2) for k, v in result.metrics.items()})
print("smoke check passed")
"""


def lowest_pins(pyproject: Path) -> dict[str, str]:
    """``name -> lowest version`` of every ``name>=X`` dependency in ``pyproject``, torch left
    out (``constraints-dev.txt`` pins it); extras are dropped from the names."""
    dependencies = tomllib.loads(pyproject.read_text())["project"]["dependencies"]
    pins = {}
    for requirement in dependencies:
        match = re.match(r"^([A-Za-z0-9_.-]+)(\[[^\]]*\])?\s*(.*)$", requirement)
        if match is None:
            raise ValueError(f"Cannot read the requirement {requirement!r}.")
        name, spec = match.group(1), match.group(3)
        lower = re.search(r">=\s*([0-9][^,\s;]*)", spec)
        if lower and name.lower() != "torch":
            pins[name] = lower.group(1)
    return pins


def _site_packages(prefix: Path) -> Path:
    purelib = sysconfig.get_path("purelib", vars={"base": str(prefix), "platbase": str(prefix)})
    return Path(purelib)


def _link_torch(site: Path) -> str:
    """Links this interpreter's torch (its packages and its metadata) into ``site``."""
    dist = importlib.metadata.distribution("torch")
    top = (dist.read_text("top_level.txt") or "torch").split()
    source = Path(str(dist.locate_file("")))
    for name in top:
        if (source / name).exists():
            (site / name).symlink_to(source / name)
    info = Path(str(dist._path))  # the .dist-info folder
    (site / info.name).symlink_to(info)
    return dist.version


def _run(command: list[str], shown: str | None = None, **kwargs) -> None:
    print("$", shown or " ".join(command), flush=True)
    subprocess.run(command, check=True, **kwargs)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--keep", action="store_true", help="keep the temporary folder")
    parser.add_argument(
        "--download-torch",
        action="store_true",
        help="let pip install torch from the index instead of linking this interpreter's",
    )
    args = parser.parse_args(argv)
    pins = lowest_pins(REPO / "pyproject.toml")
    folder = Path(tempfile.mkdtemp(prefix="udac-lowest-"))
    try:
        prefix = folder / "venv"
        venv.create(prefix, with_pip=True)
        python = str(prefix / "bin" / "python")
        if not args.download_torch:
            print(f"linked torch {_link_torch(_site_packages(prefix))} into the venv")
        constraints = folder / "lowest.txt"
        constraints.write_text("".join(f"{name}=={version}\n" for name, version in pins.items()))
        print("lowest declared versions:", ", ".join(f"{n}=={v}" for n, v in pins.items()))
        pip = [python, "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
        _run([*pip, "-c", str(REPO / "constraints-dev.txt"), "-c", str(constraints), str(REPO)])
        code = f"SHOWN = {SHOWN!r}\n{SMOKE}"
        # from outside the repository, so that the installed copy is imported
        _run([python, "-c", code], f"{python} -c <smoke check>", cwd=folder)
    except subprocess.CalledProcessError as err:
        print(f"FAILED: {' '.join(err.cmd[:4])}... exited {err.returncode}", file=sys.stderr)
        return 1
    finally:
        if args.keep:
            print(f"kept {folder}")
        else:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
