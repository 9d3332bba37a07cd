"""Export the plant of a card as a co-simulation FMU (FMI 2.0 or 3.0), written atomically.

The FMU holds:

* ``binaries/<platform>/pegvs_plant.so`` (C, no Python) and the wheel's
  ``libmujoco.so.*`` beside it (found through rpath ``$ORIGIN``);
* ``resources/model.xml`` — :func:`plant.sim.mjcf.build_mjcf` of the card, the
  very text the Python plant compiles; ``resources/pegvs.cfg`` — names,
  ranges, the variation parameters and the seed table (seed ``s`` ->
  :func:`plant.sim.variation.sample_variation` of the card and ``s``), the camera
  crop homographies, the conditions' geometry (:mod:`plant.sim.conditions`);
  ``resources/card.toml`` — the card itself; ``resources/variations.json`` — the
  seed table and the world it was drawn in, readable;
* ``sources/`` — the C sources (and FMI 3.0's ``buildDescription.xml``).

The turning eye-in-hand export (``eye_in_hand=True``, ``vsplant export-fmu
--eye-in-hand``; the card needs ``[eye_in_hand]``; any world whose MJCF features are among
:data:`EYE_FEATURES`, i.e. every world today) simulates the model of
:class:`plant.sim.eye_plant.EyePlant` instead: ``resources/model.xml`` is
:func:`plant.fmu._turning.turning_mjcf` (``build_mjcf``'s text with the eye-in-hand camera
``eye``, the textured board plate — in 4 mm squares with ``lights`` —, the eye view's lamps
``eye_lamp{i}`` and occluder bodies ``occ_eye_{s}`` of the world's features and the TCP's
hinges ``tcp_jrx/jry/jrz``, checked at export to compile to EyePlant's very model) and its
board texture travels as ``resources/pcb.png``.

The eye view's conditions (``EyePlant._place_eye_conditions``) are drawn per capture in the
C core (``pegvs_conditions.c``) from the constants :func:`eye_condition_lines` writes into
``pegvs.cfg``: the lamps' positions, directions, diffuse/specular and active flags from
stream ``STREAM_EYE_LAMPS``, the dimming of ``EYE_DIMMED`` and of the headlight, and the eye
occluder (the occluders stream, camera index the card's camera count, placed in the frame of
``eye_occluder_frame``), in a geom group that only the eye camera renders
(``EYE_OCCLUDER_GROUP``: the fixed cameras neither see nor count it). Capture numbering, as
the Python plant's (``Plant._ensure_capture``): a capture is a state rendered, numbered 0,
1, ... from the reset; the first read of any image output of a new state (a crop, a covered
fraction, the eye image) or an exposure's start makes it the next capture, and every later
read of the same state is that capture again, so a master that reads the eye image and the
crops at a state sees one capture, as ``render_eye()`` then ``crops()`` on ``EyePlant``
does.
What changes in its variable layout (:mod:`plant.fmu._variables`; the old variables keep
their names and value references):

* new inputs ``tcp.target.rx/ry/rz`` (value references 5000..5002, radians, within ±30°:
  ``wRtcp = Rx(rx) Ry(ry) Rz(rz)``, intrinsic x-y-z, as ``EyePlant.set_pose_target``),
  parameters ``start.rx/ry/rz`` (5003..5005, the same convention and range, default 0: the
  TCP rests turned at the start, as ``EyePlant.reset(p, rotation)``, and the rotation targets
  follow them unless set) and outputs ``tcp.rx/ry/rz`` (5010..5012, the measured hinge
  angles), FMI 2.0 and 3.0;
* FMI 3.0 with cameras: ``camera.eye.image`` (5100, UInt8 ``[H, W, 3]`` at the card's
  ``[eye_in_hand] image_size``) and ``camera.eye.image_bytes`` (5101, the same bytes as a
  Binary), rendered on demand from the current state like the crops before any exposure
  (``EyePlant.render_eye``: no noise; exposures concern the fixed cameras' crops only), and
  ``camera.eye.covered`` (5102, evaluation only: ``EyePlant.eye_occlusion``, the share of
  the whole eye image the occluders cover, by a segmentation render only when the eye view's
  occluder is in view);
* ``target.z``/``start.z`` reach up to 0.20 m (the start is the reference pose ``r0``,
  TCP 0.10 m above the board);
* the FMU state (the default export's layout) holds the hinges'
  angles, speeds and controls in its MuJoCo state and appends the three rotation targets
  and the three start angles.

Step-size rule (also in ``pegvs_fmu.h``): MuJoCo advances in whole steps;
after a communication step ending at master time ``t`` the FMU has taken
``round((t - t_start) / timestep)`` steps in all, so a step size that is not a
multiple of the timestep carries its remainder to the next step and the
physics never drifts more than half a timestep from the master.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import uuid
import zipfile
from pathlib import Path

import cv2
import mujoco
import numpy as np

from plant.errors import FmuBuildError
from plant.fmu._build import (
    C_DIR,
    CORE_SOURCES,
    HEADERS,
    MODEL_IDENTIFIER,
    PLATFORM_DIRS,
    WRAPPERS,
    Toolchain,
    build_binary,
    find_toolchain,
)
from plant.fmu._description import (
    build_description_fmi3,
    model_description_fmi2,
    model_description_fmi3,
)
from plant.fmu._turning import TEXTURE_FILE, check_turning_model, turning_mjcf
from plant.fmu._variables import (
    EYE_WORKSPACE_MAX,
    EYE_WORKSPACE_MIN,
    ROTATION_LIMIT,
    WORKSPACE_MAX,
    WORKSPACE_MIN,
    fmu_variables,
    variation_names,
    variation_vector,
)
from plant.sim import conditions as cond
from plant.sim.eye_in_hand import CAMERA as EYE_CAMERA
from plant.sim.eye_in_hand import reference_tcp
from plant.sim.eye_plant import (
    EYE_DIM,
    EYE_DIMMED,
    EYE_LAMP_GAIN,
    EYE_LAMP_HEIGHT,
    EYE_LAMP_LEAN,
    EYE_LAMPS,
    EYE_OCCLUDER,
    HINGES,
    STREAM_EYE_LAMPS,
    EyePlant,
    _frame_quat,
    eye_occluder_frame,
)
from plant.sim.mjcf import LIGHTS, build_mjcf, occluder_frames, sensor_layout
from plant.sim.physics import INSERTED_FRACTION, NOMINAL_HOLE, Plant
from plant.sim.variation import sample_variation
from vsdata.cards import Card
from vsdata.crop import crop_geometry
from vsdata.pose import homogeneous

EYE_FEATURES = frozenset({"lights", "occluders", "shadows", "clutter"})
"""The MJCF features (:data:`plant.sim.conditions.MJCF_FEATURES`) the turning eye-in-hand
export supports, its eye image equal to ``EyePlant.render_eye`` bit for bit
(``tests/plant/fmu/test_turning_conditions.py``); it refuses a world with any other."""
DEFAULT_SEEDS = 100
"""Seeds 0 .. DEFAULT_SEEDS-1 get a row in the FMU's seed table."""


def _g(x: float) -> str:
    return repr(float(x))


def crop_inverse_maps(plant: Plant) -> list[np.ndarray]:
    """Per camera, the map big-crop pixel -> image pixel that ``cv2.warpPerspective`` applies.

    Built exactly like :func:`vsdata.crop.extract_crop` (float32 corners,
    ``cv2.getPerspectiveTransform``) and inverted like OpenCV does (LU).
    """
    cams = plant.card.cameras
    big = cams.resolution * cams.oversample
    lo, hi = -0.5, big - 0.5
    dst = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], dtype=np.float32)
    out = []
    for cam in plant.nominal_cameras:
        geo = crop_geometry(cam, plant.nominal_hole, plant.l, cams.crop_side, cams.resolution)
        h = cv2.getPerspectiveTransform(geo.corners_px.astype(np.float32), dst)
        ok, inv = cv2.invert(h, flags=cv2.DECOMP_LU)
        if not ok:
            raise FmuBuildError(f"camera {cam.name}: the crop homography is singular")
        out.append(np.asarray(inv, dtype=np.float64))
    return out


def config_text(
    card: Card,
    guid: str,
    seed: int,
    seeds: list[int],
    plant: Plant,
    *,
    cameras: bool = True,
    eye_in_hand: bool = False,
) -> str:
    """``resources/pegvs.cfg`` for ``card`` (parsed by ``pegvs_config.c``).

    ``cameras=False`` writes ``render 0``: the FMU then never renders (its crops are not
    outputs); the camera lines stay, since the variation parameters include the cameras'.
    ``eye_in_hand`` (``plant`` an :class:`plant.sim.eye_plant.EyePlant`) adds the hinges,
    their range and the eye-in-hand camera.
    """
    box_lo, box_hi = (
        (EYE_WORKSPACE_MIN, EYE_WORKSPACE_MAX) if eye_in_hand else (WORKSPACE_MIN, WORKSPACE_MAX)
    )
    model = plant.model
    layout = sensor_layout()
    for name in ("tcp_pos", "force", "depth"):
        if layout[name][1] != 3:
            raise FmuBuildError(f"sensor {name} is expected to have 3 values")
    start = plant.start_position
    lines = [
        "# pegvs FMU configuration, written by plant.fmu.export; read by pegvs_config.c",
        "pegvs_config 1",
        f"guid {guid}",
        "model model.xml",
        "actuators tcp_x tcp_y tcp_z",
        "target_min " + " ".join(_g(v) for v in box_lo),
        "target_max " + " ".join(_g(v) for v in box_hi),
        "start_position " + " ".join(_g(v) for v in start),
        "sensor_tcp tcp_pos",
        "sensor_force force 2",
        "sensor_depth depth 2",
        f"inserted_depth {_g(INSERTED_FRACTION * card.hole.board_thickness)}",
        # an exposure while moving: its physics steps and sub-frames (plant.cell.loop)
        f"exposure {_exposure_steps(card, plant.timestep)} {card.cameras.subframes}",
        "hole_site board_top",
        "nominal_hole " + " ".join(_g(v) for v in NOMINAL_HOLE),
        # Plant._sync: sensors and renders describe the state at the current time.
        "forward_before_output 1",
        "variation_bodies part board",
        f"variation_pins {card.pins.count}",
        "variation_lights " + " ".join(LIGHTS),
        f"crop {card.cameras.resolution} {card.cameras.oversample}",
        f"render_shadows {int(bool(card.cameras.shadows) or 'shadows' in plant.features)}",
        f"render {int(cameras)}",
    ]
    lines += condition_lines(card, plant)
    if eye_in_hand:
        eye = card.eye_in_hand
        if eye is None:  # pragma: no cover - export_fmu checks it
            raise FmuBuildError(f"card {card.name!r} has no [eye_in_hand] section")
        lines += [
            "hinges " + " ".join(f"tcp_{a}" for a in HINGES),
            "hinge_min " + " ".join(_g(-ROTATION_LIMIT) for _ in HINGES),
            "hinge_max " + " ".join(_g(ROTATION_LIMIT) for _ in HINGES),
            f"eye {EYE_CAMERA} {eye.image_size[0]} {eye.image_size[1]}",
        ]
        lines += eye_condition_lines(card, plant)
    w, h = card.cameras.image_size
    for j, inv in enumerate(crop_inverse_maps(plant)):
        lines.append(f"camera cam{j} {w} {h} " + " ".join(_g(v) for v in inv.ravel()))
    k = clutter_count(plant)
    names = variation_names(card, k)
    start_values = variation_vector(plant.variation, k, plant.capture_seed)
    for (name, _unit, lo, hi), value in zip(names, start_values, strict=True):
        lines.append(f"param {name} {_g(value)} {_g(lo)} {_g(hi)}")
    lines.append(f"seed_start {int(seed)}")
    lines.append(f"seed_table {len(seeds)}")
    for s in seeds:
        row = variation_vector(sample_variation(card, s, plant.world), k, s)
        lines.append(f"seed {s} " + " ".join(_g(v) for v in row))
    if not np.isclose(model.opt.timestep, plant.timestep):
        raise FmuBuildError("inconsistent timestep")  # pragma: no cover
    return "\n".join(lines) + "\n"


def clutter_count(plant: Plant) -> int:
    """The clutter components of the plant's MJCF (0 without the clutter feature)."""
    return plant.card.conditions.clutter if "clutter" in plant.features else 0


def condition_lines(card: Card, plant: Plant) -> list[str]:
    """The conditions' part of ``pegvs.cfg``: the card's per-capture ranges and the geometry
    of the elements the plant's MJCF has (see ``pegvs_config.c``)."""
    r = card.conditions
    n = r.noise
    out = [
        "conditions 1",
        "condition_ranges "
        + " ".join(_g(v) for v in (r.lights, r.occluders, n.read, n.shot, n.gain, n.defocus)),
    ]
    if "lights" in plant.features:
        el, dist = cond.LOCAL_LIGHT_ELEVATION, cond.LOCAL_LIGHT_DISTANCE
        out.append(f"local_lights {cond.LOCAL_LIGHTS} " + " ".join(_g(v) for v in (*el, *dist)))
    if "shadows" in plant.features:
        out.append(f"shadow_light {_g(cond.SHADOW_DISTANCE)}")
    if "occluders" in plant.features:
        out.append(
            "occluder_geometry "
            + " ".join(
                _g(v)
                for v in (
                    cond.OCCLUDER_PRESENT,
                    *cond.OCCLUDER_PLANE,
                    *cond.OCCLUDER_DEPTH,
                    cond.OCCLUDER_THICKNESS,
                    *cond.OCCLUDER_AWAY,
                )
            )
        )
        for f in occluder_frames(card):
            out.append(
                "occluder_frame " + " ".join(_g(v) for v in (*f.c, *f.h, *f.u, *f.v, *f.w, f.side))
            )
    if "clutter" in plant.features:
        out.append(f"clutter {clutter_count(plant)} {_g(cond.CLUTTER_HIDE)}")
    return out


def eye_condition_lines(card: Card, plant: Plant) -> list[str]:
    """The eye-in-hand view's conditions in ``pegvs.cfg`` (``plant`` an
    :class:`plant.sim.eye_plant.EyePlant`; see ``EyePlant._place_eye_conditions``): the frame
    its lamps and occluder go in (:func:`plant.sim.eye_plant.eye_occluder_frame` of the eye
    camera at ``r0``) with the occluder bodies' quaternion, the lamps, the lights dimmed with
    the headlight, and the occluder's bodies and camera index (the card's camera count)."""
    feats = plant.features & {"lights", "occluders"}
    if not feats:
        return []
    at_r0 = homogeneous(np.eye(3), reference_tcp(card))
    f = eye_occluder_frame(card, plant.camera_pose(at_r0))  # type: ignore[attr-defined]
    quat = _frame_quat(f)
    out = [
        "eye_frame "
        + " ".join(_g(v) for v in (*f.c, *f.h, *f.u, *f.v, *f.w, f.side, *quat.tolist()))
    ]
    if "lights" in feats:
        lo, hi = EYE_LAMP_HEIGHT
        out.append(
            f"eye_lamps eye_lamp {EYE_LAMPS} {STREAM_EYE_LAMPS} "
            + " ".join(_g(v) for v in (EYE_LAMP_GAIN, lo, hi, EYE_LAMP_LEAN, EYE_DIM))
        )
        out.append("eye_dimmed " + " ".join(EYE_DIMMED))
    if "occluders" in feats:
        out.append(f"eye_occluders {EYE_OCCLUDER} {card.cameras.count}")
    return out


def _guid(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p)
    return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=4)) + "}"


def _check_seed(seed: int, n_seeds: int) -> list[int]:
    if n_seeds < 1:
        raise FmuBuildError(f"the seed table needs at least one seed, got {n_seeds}")
    if seed < -1:
        raise FmuBuildError(f"seed must be -1 or >= 0, got {seed}")
    seeds = list(range(n_seeds))
    if seed >= n_seeds:
        seeds.append(seed)
    return seeds


def export_fmu(
    card: Card,
    fmi_version: int,
    out: str | os.PathLike[str],
    *,
    seed: int = 0,
    n_seeds: int = DEFAULT_SEEDS,
    toolchain: Toolchain | None = None,
    cameras: bool = True,
    world: cond.World | str = cond.NONE,
    eye_in_hand: bool = False,
) -> Path:
    """Write the FMU of ``card`` for FMI ``fmi_version`` (2 or 3) to ``out``; return its path.

    ``world`` (default the clean one; ``vsplant export-fmu`` defaults to ``default``) is
    the world the FMU simulates: its MJCF has that world's condition elements, its seed
    table holds variations drawn in it, and the master may lower the per-capture
    strengths (``conditions.*``) with ``seed = -1``.

    ``seed`` is the default of the FMU's ``seed`` parameter (its variation
    values are the start values of the ``variation.*`` parameters); the seed
    table holds seeds ``0 .. n_seeds-1`` (and ``seed``).  Nothing is written
    at ``out`` unless the whole FMU could be built.  ``cameras=False`` (FMI 3.0) leaves
    the camera crops out of the outputs, for masters that cannot read UInt8 arrays or
    Binary values (OMSimulator): the FMU then renders nothing and needs no OpenGL.  An
    FMI 2.0 FMU has no camera outputs either way.

    ``eye_in_hand=True`` exports the turning eye-in-hand plant (the module docstring): the
    card needs an ``[eye_in_hand]`` section and the world's MJCF features must be among
    :data:`EYE_FEATURES` (the eye view's lamps and occluder are drawn per capture as
    ``EyePlant`` draws them).
    """
    if fmi_version not in WRAPPERS:
        raise FmuBuildError(f"FMI version must be 2 or 3, got {fmi_version!r}")
    out_path = Path(out)
    if out_path.suffix.lower() != ".fmu":
        raise FmuBuildError(f"the output must end in .fmu, got {out_path}")
    if out_path.is_dir():
        raise FmuBuildError(f"{out_path} is a directory")
    if not out_path.parent.is_dir():
        raise FmuBuildError(f"directory {out_path.parent} does not exist")
    seeds = _check_seed(seed, n_seeds)
    w = cond.parse_world(world)
    if eye_in_hand:
        if card.eye_in_hand is None:
            raise FmuBuildError(
                f"card {card.name!r} has no [eye_in_hand] section: --eye-in-hand needs one"
            )
        unsupported = sorted(w.features(card) - EYE_FEATURES)
        if unsupported:
            raise FmuBuildError(
                f"--eye-in-hand exports worlds with {', '.join(sorted(EYE_FEATURES))} only, not"
                f" {w.name!r}: {', '.join(unsupported)} of the turning plant is not in the FMU"
            )
    tc = toolchain or find_toolchain()
    binary = build_binary(fmi_version, tc)

    texture = b""
    if eye_in_hand:
        xml, texture = turning_mjcf(card, w.features(card))
        check_turning_model(card, w.features(card), xml, texture)
    else:
        xml = build_mjcf(card, w.features(card))
    variation = sample_variation(card, seed if seed >= 0 else 0, w)
    plant_type = EyePlant if eye_in_hand else Plant
    plant = plant_type(card, variation=variation, seed=max(seed, 0))
    try:
        if not eye_in_hand and plant.mjcf != xml:
            raise FmuBuildError(
                "plant.sim.mjcf.build_mjcf is not deterministic"
            )  # pragma: no cover
        card_bytes = card.path.read_bytes()
        guid = _guid(
            xml.encode(),
            card_bytes,
            str(fmi_version).encode(),
            binary.read_bytes(),
            str(seed).encode(),
            str(n_seeds).encode(),
            b"" if cameras else b"no-cameras",
            json.dumps(w.to_dict(), sort_keys=True).encode(),
            *((b"eye-in-hand", texture) if eye_in_hand else ()),
        )
        cfg = config_text(card, guid, seed, seeds, plant, cameras=cameras, eye_in_hand=eye_in_hand)
        variables = fmu_variables(
            card,
            variation,
            seed,
            plant.start_position,
            fmi_version,
            cameras=cameras,
            clutter=clutter_count(plant),
            eye_in_hand=eye_in_hand,
        )
        k = clutter_count(plant)
        timestep = plant.timestep
    finally:
        plant.close()

    sources = [*CORE_SOURCES, WRAPPERS[fmi_version], *HEADERS]
    model_name = f"pegvs_{card.name}" + ("_eye" if eye_in_hand else "")
    description = (
        f"pegvs insertion plant for {card.name} ({card.description}): MuJoCo "
        f"{mujoco.__version__} physics, TCP position targets in, TCP/force/depth out"
        + ("" if cameras or fmi_version == 2 else " (exported without camera outputs)")
    )
    if eye_in_hand:
        description += (
            "; the turning eye-in-hand plant: TCP rotation targets tcp.target.rx/ry/rz in,"
            " tcp.rx/ry/rz out"
            + (", the eye-in-hand image camera.eye.image" if cameras and fmi_version == 3 else "")
        )
    if fmi_version == 2:
        md = model_description_fmi2(
            model_name=model_name,
            guid=guid,
            description=description,
            variables=variables,
            timestep=timestep,
            source_files=sources,
        )
    else:
        md = model_description_fmi3(
            model_name=model_name,
            guid=guid,
            description=description,
            variables=variables,
            timestep=timestep,
        )
    table = {
        "card": card.name,
        "world": w.to_dict(),
        "seed_start": seed,
        "parameters": [n for n, *_ in variation_names(card, k)],
        "seeds": {str(s): variation_vector(sample_variation(card, s, w), k, s) for s in seeds},
    }
    platform = PLATFORM_DIRS[fmi_version]
    files: list[tuple[str, bytes]] = [
        ("modelDescription.xml", md.encode()),
        (f"binaries/{platform}/{MODEL_IDENTIFIER}.so", binary.read_bytes()),
        (f"binaries/{platform}/{tc.mujoco_soname}", tc.mujoco_library.read_bytes()),
        ("resources/model.xml", xml.encode()),
        ("resources/pegvs.cfg", cfg.encode()),
        ("resources/card.toml", card_bytes),
        ("resources/variations.json", (json.dumps(table, indent=1) + "\n").encode()),
    ]
    if eye_in_hand:
        files.append((f"resources/{TEXTURE_FILE}", texture))
    files += [(f"sources/{name}", (C_DIR / name).read_bytes()) for name in sources]
    if fmi_version == 3:
        files.append(
            (
                "sources/buildDescription.xml",
                build_description_fmi3(sources, tc.mujoco_soname).encode(),
            )
        )
    _write_zip_atomically(out_path, files)
    return out_path


def _write_zip_atomically(out: Path, files: list[tuple[str, bytes]]) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    try:
        with os.fdopen(fd, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as zf:
            for name, data in files:
                info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = (
                    0o755 if name.endswith(".so") or ".so." in name else 0o644
                ) << 16
                zf.writestr(info, data)
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _exposure_steps(card: Card, timestep: float) -> int:
    """Physics steps of the card's exposure, as :func:`plant.cell.loop.run_controller` counts
    them (rounded up, a hair of slack for rounding)."""
    return math.ceil(card.robot.exposure_time / timestep - 1e-9)
