"""Helper of scripts/device-check: the steps that are easier in Python than in bash.

Standard library only, plus ``packaging`` (pip's vendored copy where the package is absent),
so that it runs on a GPU machine before anything is installed there:

    device_check.py roots [--with-matplotlib]  what pip downloads for the device (never torch)
    device_check.py optional                   what it downloads with --no-deps
    device_check.py keep SRC DEST [--with-matplotlib]
                                               move the downloaded wheels worth carrying
    device_check.py cuda                       GPU, torch and CUDA versions; exit 1 without CUDA
    device_check.py plan WHEELS                the wheel files this interpreter still needs
    device_check.py verify                     rtrl's requirement tree is installed
    device_check.py junit FILE                 pytest's JUnit XML: passed, or why not
    device_check.py bench CSV                  the bench's steps/s and ms/update

The device set is the dependency closure of rtrl's requirements (pyproject.toml: run time,
the ``mujoco`` extra, pytest and hypothesis from ``dev``, the build backend), without torch,
without the dependencies in UNUSED (parts that rtrl's GPU checks never import; size: the
working tree and the wheels must fit in 64 MiB) and without NOT_CARRIED unless asked for.
"""

from __future__ import annotations

import csv
import importlib.metadata as metadata
import re
import shutil
import sys
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

try:
    from packaging.requirements import Requirement
    from packaging.specifiers import SpecifierSet
    from packaging.version import Version
except ImportError:  # a machine with torch but not packaging: pip brings its own
    from pip._vendor.packaging.requirements import Requirement  # type: ignore[assignment]
    from pip._vendor.packaging.specifiers import SpecifierSet  # type: ignore[assignment]
    from pip._vendor.packaging.version import Version  # type: ignore[assignment]

ROOT = Path(__file__).resolve().parent.parent

MACHINE_OWNED = {"torch"}
"""Never downloaded, carried or installed: the GPU machine's own CUDA build is what is tested
(its nvidia-* and triton wheels come with it)."""

NOT_CARRIED = {
    "matplotlib": (
        "every training run draws curve.png at each evaluation (rtrl.training.plot), so the "
        "bench and the CUDA bench test need it, but with pillow and fonttools it is 25 MiB: "
        "the GPU machine's own is used (the lent machines have it); "
        "scripts/device-check --prepare --with-matplotlib carries it"
    ),
}
"""rtrl requirements not carried by default: ``verify`` fails where the machine lacks them."""

TENSORBOARD_SERVER = (
    "TensorBoard's server and image summaries: torch.utils.tensorboard.SummaryWriter, "
    "which rtrl uses for scalars, imports none of it"
)
UNUSED = {
    ("mujoco", "mujoco-studio"): "MuJoCo's viewer: import mujoco does not load it",
    ("mujoco", "pyopengl"): "MuJoCo's OpenGL rendering: rtrl steps MuJoCo without rendering",
    ("tensorboard", "grpcio"): TENSORBOARD_SERVER,
    ("tensorboard", "tensorboard-data-server"): TENSORBOARD_SERVER,
    ("tensorboard", "werkzeug"): TENSORBOARD_SERVER,
    ("tensorboard", "markdown"): TENSORBOARD_SERVER,
    ("tensorboard", "pillow"): TENSORBOARD_SERVER,
    ("imageio", "pillow"): "image files: Gymnasium imports imageio only to save videos",
}
"""``(package, dependency)``: dependencies not carried, and not required by ``verify``."""

ROOT_EXTRAS = ("mujoco",)
"""rtrl extras whose requirements the device needs (HalfCheetah-v5 for the bench)."""

TEST_TOOLS = ("pytest", "hypothesis")
"""rtrl's dev requirements that the test run needs (test modules import hypothesis)."""

OPTIONAL_EXTRAS = ("bench",)
"""rtrl extras carried as their own wheels only (``pip download --no-deps``: Stable-Baselines3
requires torch, which must never be downloaded); used where they import (the bench's sb3
contestant), not required by ``verify``."""

WITH_MATPLOTLIB = "--with-matplotlib"


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def applies(req: Requirement, extras: Iterable[str] = ()) -> bool:
    """Whether ``req`` holds here for a distribution asked for with ``extras``."""
    if req.marker is None:
        return True
    return any(req.marker.evaluate({"extra": e}) for e in ("", *extras))


def pyproject() -> dict[str, Any]:
    import tomllib  # Python >= 3.11: --prepare runs on the dev machine

    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def pyproject_requirements(with_matplotlib: bool = False) -> list[Requirement]:
    """rtrl's requirements on the device (see the module docstring), torch left out."""
    data = pyproject()
    project, extras = data["project"], data["project"]["optional-dependencies"]
    lines = [*project["dependencies"], *data["build-system"]["requires"]]
    lines += [line for extra in ROOT_EXTRAS for line in extras[extra]]
    lines += [line for line in extras["dev"] if canonical(Requirement(line).name) in TEST_TOOLS]
    skip = MACHINE_OWNED | (set() if with_matplotlib else set(NOT_CARRIED))
    reqs = [Requirement(line) for line in lines]
    return [r for r in reqs if canonical(r.name) not in skip and applies(r)]


def cmd_roots(*flags: str) -> int:
    """One requirement a line: what ``pip download`` fetches for the device."""
    for req in pyproject_requirements(WITH_MATPLOTLIB in flags):
        print(str(req).split(";")[0].strip())
    return 0


def optional_requirements() -> list[Requirement]:
    extras = pyproject()["project"]["optional-dependencies"]
    reqs = [Requirement(line) for extra in OPTIONAL_EXTRAS for line in extras[extra]]
    return [r for r in reqs if canonical(r.name) not in MACHINE_OWNED and applies(r)]


def cmd_optional() -> int:
    """One requirement a line: what ``pip download --no-deps`` fetches for the device."""
    for req in optional_requirements():
        print(str(req).split(";")[0].strip())
    return 0


def wheel_name(path: Path) -> tuple[str, str]:
    name, version = path.name.split("-")[:2]
    return canonical(name), version


def wheel_requirements(path: Path) -> list[Requirement]:
    with zipfile.ZipFile(path) as archive:
        meta = next(n for n in archive.namelist() if n.endswith(".dist-info/METADATA"))
        text = archive.read(meta).decode()
    return [Requirement(line) for line in re.findall(r"^Requires-Dist: (.*)$", text, re.M)]


def cmd_keep(src: str, dest: str, *flags: str) -> int:
    """Move to ``dest`` the closure of the roots among the wheels in ``src``; report sizes."""
    wheels = {wheel_name(p)[0]: p for p in sorted(Path(src).glob("*.whl"))}
    for name, path in wheels.items():
        if name in MACHINE_OWNED or name.startswith("nvidia-") or name == "triton":
            print(f"error: {path.name} was downloaded: torch must never be", file=sys.stderr)
            return 1
    roots = pyproject_requirements(WITH_MATPLOTLIB in flags) + optional_requirements()
    todo = [(canonical(r.name), tuple(sorted(r.extras))) for r in roots]
    kept: set[str] = set()
    done: set[tuple[str, tuple[str, ...]]] = set()
    why: dict[str, str] = {}
    while todo:
        name, extras = todo.pop()
        if name in MACHINE_OWNED or (name, extras) in done:
            continue
        if name not in wheels:
            print(f"error: no wheel of {name} was downloaded", file=sys.stderr)
            return 1
        kept.add(name)
        done.add((name, extras))
        for req in wheel_requirements(wheels[name]):
            dep = canonical(req.name)
            if not applies(req, extras):
                continue
            if (name, dep) in UNUSED:
                why.setdefault(dep, UNUSED[name, dep])
            elif dep in NOT_CARRIED and WITH_MATPLOTLIB not in flags:
                why.setdefault(dep, NOT_CARRIED[dep])
            else:
                todo.append((dep, tuple(sorted(req.extras))))
    mib = 1 << 20
    Path(dest).mkdir(parents=True, exist_ok=True)
    carried = dropped = 0
    for name, path in wheels.items():
        size = path.stat().st_size
        if name in kept:
            shutil.move(str(path), Path(dest) / path.name)
            print(f"  {size / mib:6.2f} MiB  {path.name}")
            carried += size
        else:
            reason = why.get(name, "needed only by wheels left out")
            print(f"  left out {size / mib:.2f} MiB  {path.name}: {reason}")
            dropped += size
    print(
        f"  {len(kept)} wheels, {carried / mib:.1f} MiB "
        f"carried ({dropped / mib:.1f} MiB downloaded and left out)"
    )
    return 0


def cmd_cuda() -> int:
    try:
        import torch
    except ImportError as error:
        print(f"device-check: error: {sys.executable} has no torch ({error})", file=sys.stderr)
        return 1
    print(
        f"python {sys.version.split()[0]} ({sys.executable}), torch {torch.__version__}, "
        f"CUDA {torch.version.cuda}"
    )
    if not torch.cuda.is_available():
        reason = "this torch has no CUDA" if torch.version.cuda is None else "no GPU visible"
        print(
            f"device-check: error: CUDA is not available ({reason}): the GPU checks need "
            "a machine with an NVIDIA GPU and a CUDA build of torch",
            file=sys.stderr,
        )
        return 1
    for i in range(torch.cuda.device_count()):
        props = torch.cuda.get_device_properties(i)
        print(
            f"GPU {i}: {props.name}, {props.total_memory / 2**30:.0f} GiB, "
            f"{props.multi_processor_count} SMs, compute capability {props.major}.{props.minor}"
        )
    return 0


def installed_version(name: str) -> Version | None:
    try:
        return Version(metadata.version(name))
    except metadata.PackageNotFoundError:
        return None


def cmd_plan(wheels: str) -> int:
    """Print the wheel files to install: those not installed here in a fitting version."""
    files = sorted(Path(wheels).glob("*.whl"))
    reqs = [req for path in files for req in wheel_requirements(path)]
    if sys.version_info >= (3, 11):
        reqs += pyproject_requirements()
    specs: dict[str, SpecifierSet] = {}
    for req in reqs:
        if applies(req, ROOT_EXTRAS):
            name = canonical(req.name)
            specs[name] = specs.get(name, SpecifierSet()) & req.specifier
    for path in files:
        name, version = wheel_name(path)
        have = installed_version(name)
        if have is not None and specs.get(name, SpecifierSet()).contains(have, prereleases=True):
            print(f"  have {name} {have}", file=sys.stderr)
        else:
            here = f" (here: {have})" if have else ""
            print(f"  install {name} {version}{here}", file=sys.stderr)
            print(path)
    return 0


def cmd_verify() -> int:
    """Walk rtrl's installed requirement tree; exit 1 naming what is missing."""
    todo = []
    for line in metadata.requires("rtrl") or []:
        req = Requirement(line)
        if applies(req, ROOT_EXTRAS) or canonical(req.name) in TEST_TOOLS:
            todo.append((req, "rtrl"))
    missing, unused, seen = [], set(), set()
    while todo:
        req, parent = todo.pop()
        name = canonical(req.name)
        have = installed_version(name)
        if have is None or not req.specifier.contains(have, prereleases=True):
            if (parent, name) in UNUSED:
                unused.add(name)
            else:
                hint = f"\n    ({NOT_CARRIED[name]})" if name in NOT_CARRIED else ""
                missing.append(f"{req} (for {parent}; here: {have or 'none'}){hint}")
            continue
        if (name, tuple(sorted(req.extras))) in seen or name in MACHINE_OWNED:
            continue
        seen.add((name, tuple(sorted(req.extras))))
        for sub in metadata.requires(name) or []:
            sub_req = Requirement(sub)
            if applies(sub_req, req.extras):
                todo.append((sub_req, name))
    if unused:
        print(f"  not installed, not used by the checks: {', '.join(sorted(unused))}")
    if missing:
        print(
            "device-check: error: missing requirements:\n  " + "\n  ".join(sorted(missing)),
            file=sys.stderr,
        )
        return 1
    print(
        f"  rtrl's {len({n for n, _ in seen})} requirements are installed "
        f"(torch {metadata.version('torch')}, matplotlib {metadata.version('matplotlib')})"
    )
    return 0


def cmd_junit(path: str) -> int:
    """Summarise pytest's JUnit XML; exit 1 unless at least one test ran and none skipped."""
    cases = []
    for case in ET.parse(path).getroot().iter("testcase"):
        # A module skipped at collection (pytest.importorskip) is reported as a case without
        # a class; it matters only if the module holds GPU tests.
        module = ROOT / (case.get("name", "").replace(".", "/") + ".py")
        skip = case.find("skipped")
        uncollected = skip is not None and not case.get("classname") and module.is_file()
        if uncollected and "mark.gpu" not in module.read_text():
            where = module.relative_to(ROOT)
            print(f"  (not collected, holds no GPU test: {where}: {skip.get('message')})")  # type: ignore[union-attr]
            continue
        cases.append(case)
    failed = [c for c in cases if c.find("failure") is not None or c.find("error") is not None]
    skipped = [c for c in cases if c.find("skipped") is not None]
    passed = len(cases) - len(failed) - len(skipped)
    for case in cases:
        state = "FAILED" if case in failed else "SKIPPED" if case in skipped else "passed"
        seconds = float(case.get("time") or 0)
        print(f"  {state:7s} {case.get('classname')}::{case.get('name')} ({seconds:.1f} s)")
        if (skip := case.find("skipped")) is not None:
            print(f"          {skip.get('message')}")
    print(f"GPU tests: {passed} passed, {len(skipped)} skipped, {len(failed)} failed")
    if not cases:
        print("device-check: error: no GPU test ran (none collected)", file=sys.stderr)
    elif skipped:
        print("device-check: error: a GPU test was skipped: it checked nothing", file=sys.stderr)
    return 0 if cases and not failed and not skipped else 1


def cmd_bench(path: str) -> int:
    with open(path, newline="") as file:
        rows = list(csv.DictReader(file))
    for row in rows:
        print(
            f"bench {row['agent']:5s} {float(row['steps_per_s']):8.1f} steps/s  "
            f"{float(row['ms_per_update']):6.2f} ms/update  "
            f"act {float(row['act_us_median']):6.1f} µs (p99 {float(row['act_us_p99']):.1f})"
        )
    return 0 if rows else 1


def main(argv: list[str]) -> int:
    commands: dict[str, Callable[..., int]] = {
        "roots": cmd_roots,
        "optional": cmd_optional,
        "keep": cmd_keep,
        "cuda": cmd_cuda,
        "plan": cmd_plan,
        "verify": cmd_verify,
        "junit": cmd_junit,
        "bench": cmd_bench,
    }
    if not argv or argv[0] not in commands:
        print(__doc__, file=sys.stderr)
        return 2
    return commands[argv[0]](*argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
