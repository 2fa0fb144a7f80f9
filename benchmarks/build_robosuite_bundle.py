"""Builds an offline robosuite bundle for the GPU machine: a slim robosuite 1.5.1 wheel plus cp312 wheels.

    python benchmarks/build_robosuite_bundle.py                          # downloads the official wheel
    python benchmarks/build_robosuite_bundle.py --source-wheel W.whl     # or takes it from a path
    python benchmarks/build_robosuite_bundle.py --out bundle --no-deps   # the slim wheel only

The official wheel (152 MB, almost all of it meshes and textures of robots that the project never loads) is
too large for one 64 MiB device call. This script finds which files under `robosuite/models/assets/` the
three RoboMimic tasks (Lift, Can, Square with Panda and the OSC_POSE arm, built by
`s2l_jax.envs.robomimic_tasks.make_env` in both action modes) actually read, and writes a wheel with the
same name, version and Python code that keeps only those assets:

  * a probe subprocess imports the official wheel's code (extracted to a temporary folder, ahead of any
    installed robosuite), records every file that Python opens below the package through an audit hook,
    builds the envs, resets and steps them, and collects every `file*` attribute of each generated MJCF
    (the meshes and textures that MuJoCo reads itself, outside Python);
  * every file outside `robosuite/models/assets/` is copied byte for byte with its original zip metadata,
    so the same source wheel always gives the same slim wheel; RECORD is rewritten with the new hashes.

Next to the slim wheel it downloads the cp312 manylinux x86_64 wheels that robosuite needs on the GPU
machine and that it lacks (`DEPS`), and writes `manifest.json` (kept assets and their sizes, the source and
output hashes, the dependency wheels). Install there, offline:

    python3 -m pip install --no-index --no-deps --target /tmp/site bundle/*.whl

Dependencies: robosuite 1.5.1 declares numpy, numba, scipy, mujoco, mink, Pillow, opencv-python, pynput,
termcolor, pytest and tqdm. Building and stepping the three tasks imports only numpy, numba, scipy, mujoco,
PIL, cv2 (the headless build serves) and termcolor; mink (whole-body IK) is imported under try/except,
pynput only by the keyboard devices, pytest and tqdm not at all. mujoco declares absl-py, etils, glfw and pyopengl and imports only
typing_extensions (which the GPU machine has, through flax) on this path, and glfw: robosuite's
`utils/ik_utils.py` imports `mujoco.viewer`, which imports glfw unconditionally. The glfw wheel carries its
own libglfw, linked only against libc, and importing it needs no display.
"""

from __future__ import annotations

import argparse
import base64
import csv
import hashlib
import io
import json
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
ROBOSUITE = "robosuite==1.5.1"
ROBOSUITE_WHEEL = "robosuite-1.5.1-py3-none-any.whl"
ROBOSUITE_SHA256 = "39810a9e9f193455fcb13a9b4846424abef77481ac3091892c2077c88dcdc153"  # as PyPI serves it
ASSET_PREFIX = "robosuite/models/assets/"
# cp312 wheels that the GPU machine lacks: mujoco at the version setup.py pins, termcolor (robosuite's logger)
# and glfw (robosuite's IK utilities import `mujoco.viewer`, which imports it)
DEPS = ("mujoco==3.9.0", "termcolor==3.4.0", "glfw==2.11.1")
TARGET_PYTHON = "3.12"
MANYLINUX = ("manylinux1", "manylinux2014", *(f"manylinux_2_{n}" for n in (17, 24, 27, 28, 31, 34, 35)))
TASKS = ("lift", "can", "square")
ACTION_MODES = ("delta", "abs")
DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "s2l_jax" / "wheels"


# -- wheels


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def record_hash(data: bytes) -> str:
    """A RECORD hash field: `sha256=` and the urlsafe base64 digest without padding (PEP 376 / 427)."""
    return "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()


def record_path(names: list[str]) -> str:
    found = [n for n in names if n.count("/") == 1 and n.endswith(".dist-info/RECORD")]
    if len(found) != 1:
        raise ValueError(f"expected one top-level *.dist-info/RECORD in the wheel, found {found}")
    return found[0]


def slim_wheel(src: Path, dst: Path, keep_assets: set[str], asset_prefix: str = ASSET_PREFIX) -> dict:
    """Copies wheel `src` to `dst` without the files under `asset_prefix` that are not in `keep_assets`.

    Entries keep their order, timestamps, permissions and compression, and RECORD lists exactly the files
    written, with their sha256 and size, so the result is a valid wheel and the same inputs give the same
    bytes. Returns the kept and dropped asset files with their sizes.
    """
    kept, dropped = {}, {}
    with zipfile.ZipFile(src) as zin:
        infos = zin.infolist()
        record = record_path([i.filename for i in infos])
        assets = {i.filename for i in infos if i.filename.startswith(asset_prefix) and not i.is_dir()}
        missing = sorted(set(keep_assets) - assets)
        if missing:
            raise ValueError(f"files to keep that are not in {src.name}: {missing[:10]}")
        rows = []
        with zipfile.ZipFile(dst, "w") as zout:
            for info in infos:
                name = info.filename
                if name == record or info.is_dir():
                    continue
                if name in assets and name not in keep_assets:
                    dropped[name] = info.file_size
                    continue
                data = zin.read(info)
                zout.writestr(_copy_info(info), data)
                rows.append((name, record_hash(data), str(len(data))))
                if name in assets:
                    kept[name] = info.file_size
            rows.append((record, "", ""))
            buf = io.StringIO()
            csv.writer(buf, lineterminator="\n").writerows(rows)
            zout.writestr(_copy_info(zin.getinfo(record)), buf.getvalue().encode())
    return {"kept": kept, "dropped": dropped}


def _copy_info(info: zipfile.ZipInfo) -> zipfile.ZipInfo:
    out = zipfile.ZipInfo(info.filename, date_time=info.date_time)
    out.compress_type = info.compress_type
    out.external_attr = info.external_attr
    out.create_system = info.create_system
    return out


def verify_wheel(path: Path) -> int:
    """Checks that RECORD lists every file of the wheel with its right hash and size; returns the count."""
    with zipfile.ZipFile(path) as z:
        names = [n for n in z.namelist() if not n.endswith("/")]
        record = record_path(names)
        rows = {r[0]: r for r in csv.reader(io.StringIO(z.read(record).decode())) if r}
        if set(rows) != set(names):
            raise ValueError(f"RECORD and the wheel's files differ: {sorted(set(rows) ^ set(names))[:10]}")
        for name in names:
            if name == record:
                continue
            data = z.read(name)
            if rows[name][1:] != [record_hash(data), str(len(data))]:
                raise ValueError(f"RECORD entry of {name} does not match its contents")
    return len(names)


def pip(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "pip", *args], check=True)


def obtain_source_wheel(source: Path | None, cache: Path, pip_args: tuple[str, ...] = ()) -> Path:
    """The official robosuite wheel: `source` if given, else the cached download, else `pip download`."""
    path = source if source is not None else cache / ROBOSUITE_WHEEL
    if source is None and not path.exists():
        cache.mkdir(parents=True, exist_ok=True)
        pip("download", "-q", "--no-deps", "--only-binary=:all:", *pip_args, "-d", str(cache), ROBOSUITE)
    if path.name != ROBOSUITE_WHEEL or not path.is_file():
        raise FileNotFoundError(f"expected the official {ROBOSUITE_WHEEL}, got {path}")
    return path


def download_deps(out: Path, deps: tuple[str, ...] = DEPS) -> list[Path]:
    """The cp312 manylinux x86_64 (or pure) wheels of `deps`, without their own dependencies."""
    before = set(out.glob("*.whl"))
    platforms = [a for p in MANYLINUX for a in ("--platform", f"{p}_x86_64")]
    pip("download", "-q", "--no-deps", "--only-binary=:all:", "--python-version", TARGET_PYTHON,
        "--implementation", "cp", *platforms, "-d", str(out), *deps)  # fmt: skip
    return sorted(set(out.glob("*.whl")) - before)


# -- which assets the tasks read


def probe_assets(source: Path, tasks: tuple[str, ...] = TASKS, modes: tuple[str, ...] = ACTION_MODES) -> dict:
    """Runs `probe` in a subprocess on the extracted `source` wheel; returns its findings (JSON)."""
    with tempfile.TemporaryDirectory(prefix="robosuite_probe_") as tmp:
        site = Path(tmp) / "site"
        with zipfile.ZipFile(source) as z:
            z.extractall(site)
        out = Path(tmp) / "probe.json"
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(ROOT)]))
        cmd = [sys.executable, __file__, "--probe", str(out), "--tasks", ",".join(tasks)]
        cmd += ["--modes", ",".join(modes)]
        subprocess.run(cmd, check=True, env=env, cwd=tmp)
        found = json.loads(out.read_text())
        if Path(found.pop("robosuite_dir")) != (site / "robosuite").resolve():
            raise RuntimeError("the probe imported another robosuite than the source wheel's")
        return found


def probe(out: Path, tasks: list[str], modes: list[str]) -> None:
    """In the probe subprocess: builds, resets and steps each task, recording the robosuite files it reads."""
    import importlib.util
    import xml.etree.ElementTree as ET

    pkg = Path(importlib.util.find_spec("robosuite").submodule_search_locations[0]).resolve()
    wheel_root = pkg.parent
    opened, listed = set(), set()

    def rel(path: Any) -> str | None:
        if isinstance(path, int):
            return None
        p = Path(os.fsdecode(path))
        p = (p if p.is_absolute() else Path.cwd() / p).resolve()
        return p.relative_to(wheel_root).as_posix() if p.is_relative_to(pkg) else None

    def hook(event: str, args: tuple) -> None:
        if event == "open" and args and (r := rel(args[0])) is not None:
            opened.add(r)
        elif event in ("os.listdir", "os.scandir", "glob.glob") and args and (r := rel(args[0] or ".")):
            listed.add(r)

    sys.addaudithook(hook)
    import numpy as np

    from s2l_jax.envs.robomimic_tasks import action_bounds, make_env

    referenced, outside = set(), set()
    for task in tasks:
        for mode in modes:
            env = make_env(task, mode)
            root = ET.fromstring(env.env.model.get_xml())
            for elem in root.iter():
                for key, value in elem.attrib.items():
                    if key.startswith("file"):  # file, and a cube texture's fileright, fileup, ...
                        r = rel(value)
                        (referenced.add(r) if r is not None else outside.add(value))
            rng = np.random.default_rng(0)
            low, high = action_bounds(mode)
            for seed in (0, 1):
                env.reset(seed=seed)
                for _ in range(5):
                    env.step(rng.uniform(low, high) if mode == "delta" else env.info()["abs_action"])
            env.close()
    # data files: not the modules nor numba's caches
    data = {p for p in opened if not (p.endswith((".py", ".pyc")) or "__pycache__" in p)}
    found = {
        "opened_assets": sorted(p for p in data if p.startswith(ASSET_PREFIX)),
        "opened_other_data": sorted(p for p in data if not p.startswith(ASSET_PREFIX)),
        "xml_referenced": sorted(referenced),
        "xml_outside_package": sorted(outside),
        "listed_asset_dirs": sorted(p for p in listed if (p + "/").startswith(ASSET_PREFIX)),
        "robosuite_dir": str(pkg),
    }
    out.write_text(json.dumps(found, indent=1))


def assets_to_keep(found: dict, asset_prefix: str = ASSET_PREFIX) -> set[str]:
    """The asset files that the probe saw opened or named in an MJCF."""
    if found["xml_outside_package"]:
        raise RuntimeError(f"the MJCF names files outside robosuite: {found['xml_outside_package'][:5]}")
    if found["listed_asset_dirs"]:  # a listing could pick files by what exists: slimming might change that
        raise RuntimeError(f"robosuite listed asset folders: {found['listed_asset_dirs'][:5]}")
    return {p for p in [*found["opened_assets"], *found["xml_referenced"]] if p.startswith(asset_prefix)}


# -- the bundle


def build(out: Path, source: Path, with_deps: bool = True, deps: tuple[str, ...] = DEPS) -> dict[str, Any]:
    """Writes the slim wheel, the dependency wheels and manifest.json into `out`; returns the manifest."""
    t0 = time.time()
    out.mkdir(parents=True, exist_ok=True)
    for stale in [*out.glob("*.whl"), out / "manifest.json"]:
        stale.unlink(missing_ok=True)
    source_sha = sha256_file(source)
    if source_sha != ROBOSUITE_SHA256:
        raise ValueError(f"{source} has sha256 {source_sha}, not that of the official {ROBOSUITE_WHEEL}")
    found = probe_assets(source)
    keep = assets_to_keep(found)
    slim = out / ROBOSUITE_WHEEL
    split = slim_wheel(source, slim, keep)
    n_files = verify_wheel(slim)
    dep_wheels = download_deps(out, deps) if with_deps else []
    files = sorted(out.glob("*.whl"))
    manifest = {
        "source_wheel": {"name": source.name, "sha256": source_sha, "bytes": source.stat().st_size},
        "slim_wheel": {
            "name": slim.name,
            "sha256": sha256_file(slim),
            "bytes": slim.stat().st_size,
            "files": n_files,
        },
        "probe": {"tasks": list(TASKS), "action_modes": list(ACTION_MODES), "robot": "Panda", **found},
        "kept_assets": split["kept"],
        "kept_asset_bytes": sum(split["kept"].values()),
        "dropped_assets": len(split["dropped"]),
        "dropped_asset_bytes": sum(split["dropped"].values()),
        "dependency_wheels": [
            {"name": w.name, "sha256": sha256_file(w), "bytes": w.stat().st_size} for w in dep_wheels
        ],
        "dependency_pins": list(deps) if with_deps else [],
        "bundle_bytes": sum(f.stat().st_size for f in files),
        "install": f"python3 -m pip install --no-index --no-deps --target /tmp/site {out.name}/*.whl",
        "build_s": round(time.time() - t0, 1),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def _mib(n: int) -> str:
    return f"{n / 2**20:7.2f} MiB"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "bundle", help="bundle folder (default: bundle/)")
    ap.add_argument(
        "--source-wheel", type=Path, help=f"the official {ROBOSUITE_WHEEL} (default: download it)"
    )
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE, help="where the download is kept")
    ap.add_argument("--no-deps", action="store_true", help="write the slim wheel only")
    ap.add_argument("--probe", type=Path, help=argparse.SUPPRESS)  # the probe subprocess's output
    ap.add_argument("--tasks", default=",".join(TASKS), help=argparse.SUPPRESS)
    ap.add_argument("--modes", default=",".join(ACTION_MODES), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.probe is not None:
        probe(args.probe, args.tasks.split(","), args.modes.split(","))
        return
    source = obtain_source_wheel(args.source_wheel, args.cache_dir)
    m = build(args.out, source, with_deps=not args.no_deps)
    print(f"\nbundle {args.out}  (manifest.json; build {m['build_s']} s)")
    print(
        f"  {m['source_wheel']['name']:<72} {_mib(m['source_wheel']['bytes'])}  (official, not in the bundle)"
    )
    print(f"  {m['slim_wheel']['name']:<72} {_mib(m['slim_wheel']['bytes'])}  "
          f"({len(m['kept_assets'])} assets kept, {m['dropped_assets']} dropped)")  # fmt: skip
    for w in m["dependency_wheels"]:
        print(f"  {w['name']:<72} {_mib(w['bytes'])}")
    print(f"  {'total':<72} {_mib(m['bundle_bytes'])}")


if __name__ == "__main__":
    main()
