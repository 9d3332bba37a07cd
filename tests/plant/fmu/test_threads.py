"""Two FMU instances on two Python threads, each from its own copy of the FMU's library.

fmpy releases the GIL in every FMI call, so the two instances really run at once.  Each
:class:`FmuPlant` unpacks its FMU anew, so its library is a second copy in the process,
while both copies share the one ``libmujoco`` (one soname) and so the one MuJoCo log
handler.  One instance steps a ramp; the other, on the second thread, presses onto the
board with an arena too small for the contacts, so that MuJoCo fails again and again.
With FMI 3.0 both render camera crops meanwhile, each copy setting up its GL context.
The errors must reach that instance only, the first must run as if alone, and once both
are closed (their libraries unloaded) MuJoCo's handler must be the host's again: the
Python bindings' errors still raise ``mujoco.FatalError``.  It runs in a child process,
since a lost or dangling handler ends a process rather than failing an assertion.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

SCRIPT = r"""
import ctypes, hashlib, json, sys, threading
from pathlib import Path
import mujoco
import numpy as np
from plant.errors import FmuError
from plant.fmu.cosim import FmuPlant

good_fmu, bad_fmu, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
RAMP = np.array([2e-4, -1e-4, -1.2e-3])

def ramp(name):
    crops = []
    with FmuPlant(good_fmu, seed=3, instance_name=name) as p:
        start = p.start_position
        for i in range(steps):
            p.set_target(start + (i + 1) / steps * (RAMP - start))
            p.step(1)
            if p.has_cameras and i % 250 == 0:  # FMI 3.0: rendered while the other renders
                crops.append(hashlib.sha256(p.crops().tobytes()).hexdigest())
        return [float(v) for v in p.tcp_position], p.force_along_l, crops

alone = ramp("alone")
done = threading.Event()
bad = {"episodes": 0, "errors": 0, "other": []}

def bad_thread():
    while True:
        with FmuPlant(bad_fmu, seed=0, instance_name="bad") as p:
            for k in range(20):  # at rest first: long calls, while the other one steps
                p.step(50)
                if p.has_cameras and k % 5 == 0:
                    p.crops()  # the first read of each copy sets up its GL context
            p.set_target([5e-4, 3e-4, -1e-3])  # onto the board: contacts
            try:
                for _ in range(400):
                    p.step(5)
            except FmuError as exc:
                bad["errors"] += "status 3" in str(exc)
            bad["episodes"] += 1
        if done.is_set():
            return

t = threading.Thread(target=bad_thread)
t.start()
try:
    together = ramp("good")
finally:
    done.set()
    t.join()

lib = ctypes.CDLL(str(next(Path(mujoco.__file__).parent.glob("libmujoco.so.*"))))
lib.mju_setLogHandler.restype = ctypes.c_void_p
lib.mju_setLogHandler.argtypes = [ctypes.c_void_p]
current = lib.mju_setLogHandler(None)  # installs MuJoCo's default, returns what was there
default = lib.mju_setLogHandler(current)
print(json.dumps({"alone": alone, "together": together, "bad": bad,
                  "handler_restored": current == default}), flush=True)
model = mujoco.MjModel.from_xml_string(Path(sys.argv[4]).read_text())
data = mujoco.MjData(model)
data.qpos[:3] = (0.0, 0.0, 1.5e-3)
data.ctrl[:3] = (5e-4, 3e-4, -1e-3)
try:
    for _ in range(2000):
        mujoco.mj_step(model, data)
    print(json.dumps({"fatal_error": False}), flush=True)
except mujoco.FatalError as exc:
    print(json.dumps({"fatal_error": "stack" in str(exc)}), flush=True)
"""


def _small_arena(fmu: Path, out: Path) -> tuple[Path, Path]:
    """A copy of ``fmu`` whose MJCF's arena is too small for contacts, and that MJCF."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "resources/model.xml":
                text = re.sub(r'<size memory="[^"]*"/>', '<size memory="20K"/>', data.decode())
                data = text.encode()
                xml = out.with_suffix(".xml")
                xml.write_text(text)
            dst.writestr(info, data)
    return out, xml


@pytest.mark.parametrize("version", [2, 3])
def test_two_library_copies_on_two_threads(
    fmu2: Path, fmu3: Path, tmp_path: Path, version: int
) -> None:
    fmu = fmu2 if version == 2 else fmu3
    bad, xml = _small_arena(fmu, tmp_path / "bad.fmu")
    res = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(fmu), str(bad), "1500", str(xml)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert res.returncode == 0 and len(lines) == 2, (res.returncode, res.stdout[-2000:], res.stderr)
    out = json.loads(lines[0])
    assert out["together"] == out["alone"]  # bit-identical: the errors never touched it
    assert len(out["alone"][2]) == (6 if version == 3 else 0)  # crops (hashes) compared too
    bad_runs = out["bad"]
    assert bad_runs["episodes"] >= 1 and bad_runs["errors"] == bad_runs["episodes"]
    assert res.stdout.count("MuJoCo error: mj_stackAlloc") == bad_runs["errors"]
    assert out["handler_restored"] is True
    assert json.loads(lines[1])["fatal_error"] is True  # the host's own MuJoCo errors raise
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
