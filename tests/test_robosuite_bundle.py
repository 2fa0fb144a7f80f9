"""The slim robosuite wheel of benchmarks/build_robosuite_bundle.py: a valid wheel, and the same physics.

The fast tests slim a tiny synthetic wheel. The slow one slims the official robosuite 1.5.1 wheel (taken from
$S2L_ROBOSUITE_WHEEL, the build script's download cache, or downloaded, ~152 MB), installs it and the
official one into separate folders and checks that Lift, Can and Square give bit-identical observations and
MuJoCo states after a seeded reset and 20 random actions, in both action modes.
"""

import csv
import importlib
import io
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
bundle = importlib.import_module("build_robosuite_bundle")

PREFIX = "fakepkg/models/assets/"
FILES = {
    "fakepkg/__init__.py": b"VERSION = '0.1'\n",
    "fakepkg/config/default.json": b'{"a": 1}\n',
    PREFIX + "base.xml": b"<mujoco/>\n",
    PREFIX + "robots/a/robot.xml": b"<mujoco model='a'/>\n",
    PREFIX + "robots/a/link.stl": bytes(range(256)) * 8,
    PREFIX + "robots/b/robot.xml": b"<mujoco model='b'/>\n",
    PREFIX + "robots/b/link.stl": b"\x01" * 5000,
    "fakepkg-0.1.dist-info/METADATA": b"Metadata-Version: 2.1\nName: fakepkg\nVersion: 0.1\n",
    "fakepkg-0.1.dist-info/WHEEL": b"Wheel-Version: 1.0\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
    "fakepkg-0.1.dist-info/top_level.txt": b"fakepkg\n",
}
RECORD = "fakepkg-0.1.dist-info/RECORD"
KEEP = {PREFIX + "base.xml", PREFIX + "robots/a/robot.xml", PREFIX + "robots/a/link.stl"}


def _fake_wheel(path: Path) -> Path:
    rows = [(n, bundle.record_hash(d), str(len(d))) for n, d in FILES.items()] + [(RECORD, "", "")]
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    with zipfile.ZipFile(path, "w") as z:
        for i, (name, data) in enumerate([*FILES.items(), (RECORD, buf.getvalue().encode())]):
            info = zipfile.ZipInfo(name, date_time=(2020, 1, 2, 3, 4, 2 * i))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, data)
    return path


def test_slim_wheel_keeps_the_code_and_the_chosen_assets(tmp_path):
    src = _fake_wheel(tmp_path / "fakepkg-0.1-py3-none-any.whl")
    assert bundle.verify_wheel(src) == len(FILES) + 1
    dst = tmp_path / "slim" / src.name
    dst.parent.mkdir()
    split = bundle.slim_wheel(src, dst, KEEP, asset_prefix=PREFIX)
    assert split["kept"] == {n: len(FILES[n]) for n in KEEP}
    assert set(split["dropped"]) == {PREFIX + "robots/b/robot.xml", PREFIX + "robots/b/link.stl"}
    assert bundle.verify_wheel(dst) == len(FILES) - 1
    with zipfile.ZipFile(src) as zs, zipfile.ZipFile(dst) as zd:
        expected = [n for n in zs.namelist() if n not in split["dropped"]]
        assert zd.namelist() == expected  # same order, RECORD last
        for name in expected[:-1]:
            a, b = zs.getinfo(name), zd.getinfo(name)
            assert zd.read(name) == FILES[name]
            assert (b.date_time, b.compress_type, b.external_attr) == (
                a.date_time,
                a.compress_type,
                a.external_attr,
            )
        rows = list(csv.reader(io.StringIO(zd.read(RECORD).decode())))
        assert [r[0] for r in rows] == expected and rows[-1] == [RECORD, "", ""]
    again = tmp_path / "again.whl"
    bundle.slim_wheel(src, again, KEEP, asset_prefix=PREFIX)
    assert again.read_bytes() == dst.read_bytes()  # the same inputs give the same bytes
    # pip takes it as the same distribution
    site = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-compile", "--target", str(site), str(dst)],
        check=True,
    )  # fmt: skip
    assert (site / "fakepkg/models/assets/robots/a/link.stl").read_bytes() == FILES[
        PREFIX + "robots/a/link.stl"
    ]
    assert not (site / "fakepkg/models/assets/robots/b").exists()
    assert (site / "fakepkg-0.1.dist-info/METADATA").read_bytes() == FILES["fakepkg-0.1.dist-info/METADATA"]


def test_slim_wheel_refuses_assets_it_does_not_have(tmp_path):
    src = _fake_wheel(tmp_path / "fakepkg-0.1-py3-none-any.whl")
    with pytest.raises(ValueError, match="not in"):
        bundle.slim_wheel(src, tmp_path / "out.whl", {PREFIX + "robots/c/robot.xml"}, asset_prefix=PREFIX)


def test_verify_wheel_catches_a_stale_record(tmp_path):
    src = _fake_wheel(tmp_path / "fakepkg-0.1-py3-none-any.whl")
    bad = tmp_path / "bad.whl"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            zout.writestr(info, b"VERSION = '0.2'\n" if info.filename == "fakepkg/__init__.py" else data)
    with pytest.raises(ValueError, match="does not match"):
        bundle.verify_wheel(bad)
    missing = tmp_path / "missing.whl"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(missing, "w") as zout:
        for info in zin.infolist():
            if info.filename != PREFIX + "base.xml":
                zout.writestr(info, zin.read(info))
    with pytest.raises(ValueError, match="differ"):
        bundle.verify_wheel(missing)


def test_assets_to_keep_joins_opened_and_referenced_files_and_refuses_surprises():
    found = {
        "opened_assets": [bundle.ASSET_PREFIX + "base.xml"],
        "xml_referenced": [bundle.ASSET_PREFIX + "robots/panda/meshes/link0.stl"],
        "xml_outside_package": [],
        "listed_asset_dirs": [],
    }
    assert bundle.assets_to_keep(found) == {*found["opened_assets"], *found["xml_referenced"]}
    with pytest.raises(RuntimeError, match="outside"):
        bundle.assets_to_keep({**found, "xml_outside_package": ["/elsewhere/mesh.stl"]})
    with pytest.raises(RuntimeError, match="listed"):
        bundle.assets_to_keep({**found, "listed_asset_dirs": [bundle.ASSET_PREFIX + "robots"]})


# -- the real wheel

ROLLOUT = """
import sys
from pathlib import Path

import numpy as np
import robosuite

from s2l_jax.envs import robomimic_tasks as rt

site = Path(sys.argv[1]).resolve()
assert Path(robosuite.__file__).resolve().is_relative_to(site), robosuite.__file__
out = {}
for task in ("lift", "can", "square"):
    for mode in ("delta", "abs"):
        env = rt.make_env(task, mode)
        rng = np.random.default_rng(7)
        low, high = rt.action_bounds(mode)
        obs, states = [env.reset(seed=3)], [env.get_state()]
        for _ in range(20):
            if mode == "delta":
                action = rng.uniform(low, high)
            else:  # the current target, moved by up to 2 cm, with a random gripper command
                action = env.controller_target()
                action[:3] += rng.uniform(-0.02, 0.02, 3)
                action[-1] = rng.uniform(-1, 1)
            o, r, done, info = env.step(action)
            obs.append(o)
            states.append(env.get_state())
        out[f"{task}_{mode}_obs"] = np.array(obs)
        out[f"{task}_{mode}_state"] = np.array(states)
        env.close()
np.savez(sys.argv[2], **out)
"""


def _official_wheel() -> Path:
    given = os.environ.get("S2L_ROBOSUITE_WHEEL")
    if given:
        if not Path(given).is_file():
            pytest.skip(f"S2L_ROBOSUITE_WHEEL={given} is not a file")
        return Path(given)
    try:
        return bundle.obtain_source_wheel(None, bundle.DEFAULT_CACHE, ("--retries", "1", "--timeout", "30"))
    except (subprocess.CalledProcessError, OSError) as e:
        pytest.skip(
            f"the official {bundle.ROBOSUITE_WHEEL} could not be obtained (set S2L_ROBOSUITE_WHEEL): {e}"
        )


def _install(wheel: Path, site: Path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "-q",
        "--no-index",
        "--no-deps",
        "--target",
        str(site),
        str(wheel),
    ]
    subprocess.run(cmd, check=True)


@pytest.mark.slow
def test_slim_robosuite_steps_like_the_official_one(tmp_path):
    source = _official_wheel()
    t0 = time.time()
    manifest = bundle.build(tmp_path / "bundle", source, with_deps=False)
    slim = tmp_path / "bundle" / bundle.ROBOSUITE_WHEEL
    assert manifest["slim_wheel"]["bytes"] == slim.stat().st_size < 20 * 2**20  # 15.2 MiB; official 145 MiB
    assert bundle.verify_wheel(slim) == manifest["slim_wheel"]["files"]
    kept = manifest["kept_assets"]
    assert bundle.ASSET_PREFIX + "robots/panda/robot.xml" in kept
    assert not any("/sawyer/" in p or "/bullet_data/" in p for p in kept)
    sites = {"full": tmp_path / "full", "slim": tmp_path / "slim"}
    _install(source, sites["full"])
    _install(slim, sites["slim"])
    assert not (sites["slim"] / "robosuite/models/assets/robots/sawyer").exists()
    runs = {}
    for name, site in sites.items():
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(ROOT)]))
        cmd = [sys.executable, "-c", ROLLOUT, str(site), str(tmp_path / f"{name}.npz")]
        runs[name] = subprocess.Popen(
            cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
    for name, proc in runs.items():
        log = proc.communicate(timeout=900)[0]
        assert proc.returncode == 0, f"{name} rollout failed:\n{log[-3000:]}"
    full, slim_out = np.load(tmp_path / "full.npz"), np.load(tmp_path / "slim.npz")
    assert sorted(full.files) == sorted(slim_out.files) and len(full.files) == 12
    for key in full.files:
        assert full[key].shape[0] == 21 and np.isfinite(full[key]).all()
        assert not np.array_equal(full[key][0], full[key][-1])  # the robot moved
        assert full[key].tobytes() == slim_out[key].tobytes(), key  # bit-identical
    print(
        f"slim wheel {slim.stat().st_size / 2**20:.2f} MiB; build, installs and rollouts {time.time() - t0:.0f} s"
    )
