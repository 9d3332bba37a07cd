"""The turning eye-in-hand model as MJCF text and a texture file (``--eye-in-hand`` exports).

:class:`plant.sim.eye_plant.EyePlant` compiles :func:`plant.sim.eye_plant.turning_spec`,
an ``mujoco.MjSpec`` grown from :func:`plant.sim.mjcf.build_mjcf`'s text by the eye-in-hand
camera ``eye``, the textured board plate ``pcb`` (its texture an in-memory buffer) and the
TCP's three hinges with their position actuators.  The FMU loads MJCF text, and
``MjSpec.to_xml`` can write neither a buffer texture nor every number exactly (it prints
about six significant digits: camera positions move by ~0.4 µm, the plate's mesh by
~0.1 µm).  So :func:`turning_mjcf` writes the text itself: ``build_mjcf``'s text with the
spec's additions, every number as its shortest exact repr, the texture as
``resources/pcb.png`` (RGB, lossless); :func:`check_turning_model` compiles it and requires
it to equal the spec's compiled model array for array (names and file paths aside), so
that the FMU simulates and renders the very model of the Python plant.
"""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import mujoco
import numpy as np

from plant.errors import FmuBuildError
from plant.sim import conditions as cond
from plant.sim.eye_in_hand import card_seed
from plant.sim.eye_plant import EYE_LAMPS, EYE_OCCLUDER, HINGES, turning_spec
from plant.sim.mjcf import build_mjcf
from vsdata.cards import Card

TEXTURE_FILE = "pcb.png"
"""The board texture's file in ``resources/`` (beside ``model.xml``)."""
_IGNORED = {"names", "name_texadr", "tex_pathadr", "paths", "npaths", "tex_colorspace"}
"""Model fields that may differ between the text and the spec: names and file paths only
(``tex_colorspace``: a buffer texture is 'auto', a PNG file 'auto' resolved on load)."""


def _f(values: object, float32: bool = False) -> str:
    a = np.asarray(values, dtype=np.float64).ravel()
    if float32:
        a = a.astype(np.float32).astype(np.float64)
    return " ".join(repr(float(v)) for v in a)


def _by_name(root: ET.Element, tag: str, name: str) -> ET.Element:
    found = [e for e in root.iter(tag) if e.get("name") == name]
    if len(found) != 1:
        raise FmuBuildError(f"build_mjcf's text has {len(found)} <{tag} name={name!r}>")
    return found[0]


def turning_mjcf(card: Card, features: frozenset[str] = frozenset()) -> tuple[str, bytes]:
    """The turning eye-in-hand model of ``card`` (with the conditions' ``features``) as MJCF
    text and the PNG bytes of its board texture (``file="pcb.png"``), compiled equal to
    ``turning_spec(card, card_seed(card), features).compile()``."""
    if card.eye_in_hand is None:
        raise FmuBuildError(f"card {card.name!r} has no [eye_in_hand] section")
    spec = turning_spec(card, card_seed(card), features)
    root = ET.fromstring(build_mjcf(card, features))
    asset = root.find("asset")
    actuator = root.find("actuator")
    if asset is None or actuator is None:
        raise FmuBuildError("build_mjcf's text lacks <asset> or <actuator>")

    tex = spec.texture("pcb")
    image = np.frombuffer(bytes(tex.data), dtype=np.uint8).reshape(tex.height, tex.width, 3)
    ok, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise FmuBuildError("cannot encode the board texture as PNG")  # pragma: no cover
    ET.SubElement(asset, "texture", name="pcb", type="2d", file=TEXTURE_FILE)
    mat = spec.material("pcb")
    ET.SubElement(
        asset,
        "material",
        name="pcb",
        texture="pcb",
        specular=_f(mat.specular),
        shininess=_f(mat.shininess),
        rgba=_f(mat.rgba, float32=True),
    )
    mesh = spec.mesh("pcb")
    ET.SubElement(
        asset,
        "mesh",
        name="pcb",
        vertex=_f(mesh.uservert, float32=True),
        texcoord=_f(mesh.usertexcoord, float32=True),
        face=" ".join(str(int(i)) for i in mesh.userface),
        inertia="shell",
    )
    plate = spec.geom("pcb")
    _by_name(root, "body", "board").append(
        ET.Element(
            "geom",
            name="pcb",
            type="mesh",
            mesh="pcb",
            material="pcb",
            contype=str(plate.contype),
            conaffinity=str(plate.conaffinity),
            group=str(plate.group),
        )
    )
    worldbody = root.find("worldbody")
    if worldbody is None:
        raise FmuBuildError("build_mjcf's text lacks <worldbody>")
    for i in range(EYE_LAMPS):  # the eye-in-hand view's lamps (features "lights")
        if "lights" not in features:
            break
        lamp = spec.light(f"eye_lamp{i}")
        worldbody.append(
            ET.Element(
                "light",
                name=f"eye_lamp{i}",
                pos=_f(lamp.pos),
                dir=_f(lamp.dir),
                directional="false",
                active="true" if lamp.active else "false",
                cutoff=_f(lamp.cutoff, float32=True),
                exponent=_f(lamp.exponent, float32=True),
                attenuation=_f(lamp.attenuation, float32=True),
                diffuse=_f(lamp.diffuse, float32=True),
                specular=_f(lamp.specular, float32=True),
                ambient=_f(lamp.ambient, float32=True),
                castshadow="true" if lamp.castshadow else "false",
            )
        )
    for s in range(cond.OCCLUDER_SLOTS):  # the eye-in-hand view's occluders ("occluders")
        if "occluders" not in features:
            break
        name = f"{EYE_OCCLUDER}{s}"
        body, geom = spec.body(name), spec.geom(name)
        element = ET.SubElement(worldbody, "body", name=name, pos=_f(body.pos), quat=_f(body.quat))
        ET.SubElement(
            element,
            "geom",
            name=name,
            type="box",
            size=_f(geom.size),
            contype=str(geom.contype),
            conaffinity=str(geom.conaffinity),
            group=str(geom.group),
            material=geom.material,
        )
    tcp = _by_name(root, "body", "tcp")
    last_joint = max(i for i, e in enumerate(tcp) if e.tag == "joint")
    for k, name in enumerate(HINGES):
        joint = spec.joint(f"tcp_j{name}")
        tcp.insert(
            last_joint + 1 + k,
            ET.Element("joint", name=f"tcp_j{name}", type="hinge", axis=_f(joint.axis)),
        )
    cam = spec.camera("eye")
    tcp.append(
        ET.Element(
            "camera",
            name="eye",
            pos=_f(cam.pos),
            quat=_f(cam.quat),
            fovy=_f(cam.fovy),
            resolution=" ".join(str(int(v)) for v in cam.resolution),
        )
    )
    for name in HINGES:
        act = spec.actuator(f"tcp_{name}")
        ET.SubElement(
            actuator,
            "general",
            name=f"tcp_{name}",
            joint=f"tcp_j{name}",
            input="pos",
            gaintype="fixed",
            biastype="affine",
            gainprm=_f(act.gainprm[:1]),
            biasprm=_f(act.biasprm[:3]),
        )
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n", png.tobytes()


def compile_files(xml: str, png: bytes) -> mujoco.MjModel:
    """Compile the text as the FMU does (``mj_loadXML`` of ``resources/model.xml``, the
    texture file beside it)."""
    with tempfile.TemporaryDirectory(prefix="pegvs-turning-") as tmp:
        (Path(tmp) / "model.xml").write_text(xml)
        (Path(tmp) / TEXTURE_FILE).write_bytes(png)
        try:
            return mujoco.MjModel.from_xml_path(str(Path(tmp) / "model.xml"))
        except ValueError as exc:
            raise FmuBuildError(f"the turning model's MJCF does not compile: {exc}") from None


def model_differences(a: mujoco.MjModel, b: mujoco.MjModel) -> list[str]:
    """The fields in which two compiled models differ (names and file paths aside)."""
    out = []
    for name in sorted(dir(a)):
        if name.startswith("_") or name in _IGNORED:
            continue
        try:
            x, y = getattr(a, name), getattr(b, name)
        except Exception:
            continue
        if isinstance(x, np.ndarray):
            if x.shape != y.shape or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                out.append(name)
        elif isinstance(x, int | float) and not isinstance(x, bool) and x != y:
            out.append(name)
    for group in ("opt", "vis", "stat"):
        ga, gb = getattr(a, group), getattr(b, group)
        for name in dir(ga):
            if name.startswith("_"):
                continue
            x, y = getattr(ga, name), getattr(gb, name)
            if isinstance(x, np.ndarray | int | float) and not np.array_equal(x, y):
                out.append(f"{group}.{name}")
    return out


def check_turning_model(card: Card, features: frozenset[str], xml: str, png: bytes) -> None:
    """Raise :class:`FmuBuildError` unless the text compiles to the Python plant's model."""
    got = compile_files(xml, png)
    want = turning_spec(card, card_seed(card), features).compile()
    diff = model_differences(got, want)
    if diff:
        raise FmuBuildError(
            "the turning model's MJCF does not compile to EyePlant's model; it differs in "
            + ", ".join(diff[:12])
        )
