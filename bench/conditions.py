"""Benchmark: what the plant's conditions cost a capture (plant.sim.conditions).

Measured in one run, on one card and seed, in alternating rounds (medians), each against
the clean world measured in the same rounds (ratios of medians):

1. **Render alone** (both cameras, ``SceneRenderer.render``, no crop) of the MJCF of
   each condition's elements: the clean MJCF; the ``lights`` MJCF with its local lights
   off (the finer tessellation of the board alone: the ``mask_fine`` overlay); with the
   local lights on (tessellation and lights); the ``shadows`` MJCF (the shadow-casting
   key light: a shadow map per frame); the ``occluders`` MJCF (their boxes in view); the
   ``clutter`` MJCF (every component there).
2. **A whole capture** (``Plant.crops()`` of a new state: the per-capture draws and
   writes, the renders, the sensor noise, the crops) in the worlds ``none``, ``lights``,
   ``shadows``, ``noise``, ``occluders``, ``clutter``, ``default`` and ``all``; and the
   fraction of each crop an occluder covers (``Plant.occlusion``: a segmentation render
   of the cameras with an occluder in view) on top, for ``occluders``, ``default`` and
   ``all``.
3. **The sensor noise alone** (``apply_noise`` on one camera's image).

The load average is recorded before and after: the machine is shared.  Prints the
figures and writes ``bench/conditions.json``.

    python bench/conditions.py [--card LED] [--captures 40] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from statistics import median
from typing import Any

import mujoco
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from plant import Plant
from plant.sim import conditions as cond
from plant.sim.mjcf import build_mjcf
from plant.sim.render import SceneRenderer
from plant.sim.variation import no_variation, sample_variation
from vsdata.cards import Card, load_card

SEED = 3
WORLDS = ("none", "lights", "shadows", "noise", "occluders", "clutter", "default", "all")
COVERED = ("occluders", "default", "all")


def _render_setups(card: Card) -> dict[str, tuple[mujoco.MjModel, mujoco.MjData, bool]]:
    """Model, data and shadow flag of each render-only setup (nominal plant, pins over the
    hole, the per-capture elements put where a capture of 'all' puts them)."""
    out: dict[str, tuple[mujoco.MjModel, mujoco.MjData, bool]] = {}
    plant = Plant(card, no_variation(card, "all", SEED), seed=SEED)
    plant.reset(plant.nominal_hole + np.array([0.0, 0.0, 1e-3]))
    plant.render()  # a capture of 'all': lights and occluders written into plant.model
    shows = {
        "none": frozenset(),
        "lights: tessellation only": frozenset({"lights"}),
        "lights: tessellation + 2 local lights": frozenset({"lights"}),
        "shadows": frozenset({"shadows"}),
        "occluders": frozenset({"occluders"}),
        "clutter": frozenset({"clutter"}),
    }
    for name, features in shows.items():
        model = mujoco.MjModel.from_xml_string(build_mjcf(card, features))
        data = mujoco.MjData(model)
        data.qpos[:3] = plant.data.qpos[:3]
        for field in ("light_pos", "light_dir", "light_diffuse", "light_specular", "light_active"):
            for i in range(model.nlight):
                j = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_LIGHT, model.light(i).name)
                getattr(model, field)[i] = getattr(plant.model, field)[j]
        for b in range(model.nbody):
            j = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, model.body(b).name)
            model.body_pos[b], model.body_quat[b] = (
                plant.model.body_pos[j],
                plant.model.body_quat[j],
            )
        for g in range(model.ngeom):
            j = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_GEOM, model.geom(g).name)
            model.geom_size[g] = plant.model.geom_size[j]
        if name == "lights: tessellation only":
            for i in range(cond.LOCAL_LIGHTS):
                model.light_active[
                    mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, f"local{i}")
                ] = 0
        if name == "shadows":
            model.light_active[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, "shadow")] = 1
        mujoco.mj_forward(model, data)
        out[name] = (model, data, "shadows" in features)
    plant.close()
    return out


def _time_renders(setup: tuple[mujoco.MjModel, mujoco.MjData, bool], card: Card, n: int) -> float:
    model, data, shadows = setup
    w, h = card.cameras.image_size
    renderer = SceneRenderer(model, w, h, shadows)
    try:
        for j in range(card.cameras.count):  # warm
            renderer.render(model, data, f"cam{j}")
        t0 = time.perf_counter()
        for _ in range(n):
            for j in range(card.cameras.count):
                renderer.render(model, data, f"cam{j}")
        return (time.perf_counter() - t0) / n
    finally:
        renderer.close()


def _time_captures(plant: Plant, n: int, covered: bool) -> float:
    p = plant.nominal_hole + np.array([0.0, 0.0, 1e-3])
    plant.place(p)
    plant.crops()
    t0 = time.perf_counter()
    for _ in range(n):
        plant.place(p)  # a new state: a new capture
        plant.crops()
        if covered:
            plant.occlusion  # noqa: B018 - the segmentation render is what is timed
    return (time.perf_counter() - t0) / n


def main() -> None:
    """Run the benchmark, print the figures, write ``bench/conditions.json``."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--card", default="LED")
    ap.add_argument("--captures", type=int, default=40, help="captures (or renders) per timing")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("conditions.json"))
    args = ap.parse_args()
    card = load_card(args.card)
    load_before = os.getloadavg()

    setups = _render_setups(card)
    plants = {w: Plant(card, sample_variation(card, SEED, w), seed=SEED) for w in WORLDS}
    render_t: dict[str, list[float]] = {k: [] for k in setups}
    capture_t: dict[str, list[float]] = {k: [] for k in WORLDS}
    covered_t: dict[str, list[float]] = {k: [] for k in COVERED}
    noise_t: list[float] = []
    images = plants["none"].render()
    draw = cond.draw_capture(card, cond.DEFAULT, SEED, 0, (), frozenset())
    for _ in range(args.rounds):
        for name, setup in setups.items():
            render_t[name].append(_time_renders(setup, card, args.captures))
        for w in WORLDS:
            capture_t[w].append(_time_captures(plants[w], args.captures, covered=False))
        for w in COVERED:
            covered_t[w].append(_time_captures(plants[w], args.captures, covered=True))
        t0 = time.perf_counter()
        for k in range(args.captures):
            cond.apply_noise(images[0], draw.noise[0], SEED, k, 0)
        noise_t.append((time.perf_counter() - t0) / args.captures)
    for p in plants.values():
        p.close()
    load_after = os.getloadavg()

    def ms(values: list[float]) -> float:
        return round(median(values) * 1e3, 3)

    base_render = median(render_t["none"])
    base_capture = median(capture_t["none"])
    render = {
        k: {"ms": ms(v), "x_clean": round(median(v) / base_render, 2)} for k, v in render_t.items()
    }
    capture = {
        k: {"ms": ms(v), "x_clean": round(median(v) / base_capture, 2)}
        for k, v in capture_t.items()
    }
    covered = {
        k: {"ms": ms(v), "x_clean": round(median(v) / base_capture, 2)}
        for k, v in covered_t.items()
    }
    record: dict[str, Any] = {
        "card": card.name,
        "seed": SEED,
        "cameras": card.cameras.count,
        "image_size": list(card.cameras.image_size),
        "rounds": args.rounds,
        "per_timing": args.captures,
        "render_both_cameras": render,
        "capture_both_cameras": capture,
        "capture_with_covered_fraction": covered,
        "noise_one_camera_ms": ms(noise_t),
        "fine_mask_triangles": int(_fine_triangles(card)),
        "load_average": {"before": list(load_before), "after": list(load_after)},
        "note": "medians over alternating rounds; x_clean against the clean world in the same"
        " rounds; the machine is shared (load average)",
    }
    print(f"conditions on {card.name}, 2 cameras at {card.cameras.image_size} px")
    print("render alone (both cameras):")
    for name, v in render.items():
        print(f"  {name:40s} {v['ms']:7.3f} ms  x{v['x_clean']}")
    print("a whole capture (draws, renders, noise, crops):")
    for name, v in capture.items():
        print(f"  {name:40s} {v['ms']:7.3f} ms  x{v['x_clean']}")
    print("  ... with the covered fraction measured:")
    for name, v in covered.items():
        print(f"  {name:40s} {v['ms']:7.3f} ms  x{v['x_clean']}")
    print(f"sensor noise on one camera's image: {record['noise_one_camera_ms']} ms")
    print(f"load average {load_before[0]:.1f} -> {load_after[0]:.1f}")
    args.out.write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {args.out}")


def _fine_triangles(card: Card) -> int:
    from plant.sim.mjcf import _fine_mask

    return _fine_mask(card).triangles


if __name__ == "__main__":
    main()
