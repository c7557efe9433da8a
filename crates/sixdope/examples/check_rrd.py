#!/usr/bin/env python3
"""Checks that an .rrd written by sixdope's rerun logger (cargo feature `rerun`) loads in the rerun
SDK of the same version (0.36) and holds what the logger promises.

    python3 -m venv /tmp/rrvenv && /tmp/rrvenv/bin/pip install 'rerun-sdk==0.36.3'
    cargo run --release -p sixdope --features rerun --example rerun_smoke -- /tmp/smoke.rrd 6
    /tmp/rrvenv/bin/python crates/sixdope/examples/check_rrd.py /tmp/smoke.rrd --frames 6

A tracking run's recording is checked the same way:

    sixdope track SEQ --out OUT --rerun /tmp/run.rrd      # a build with --features rerun
    /tmp/rrvenv/bin/python crates/sixdope/examples/check_rrd.py /tmp/run.rrd --frames N

Prints the store summary (one line per chunk), checks every expected (entity, component) column,
the frame timeline of the images (the field's render only at some of them in a tracking run), decodes one colour/depth frame and compares the measured depth
with the logged object pose. Works on any recording of the logger (a tracking run's too): it needs
at least one keyframe and one point set, whatever their names. Exits non-zero on the first failed
check.
"""

from __future__ import annotations

import argparse
import struct
import sys
from collections import defaultdict

import rerun as rr

EXPECTED = [
    ("/world", "ViewCoordinates:xyz"),
    ("/world/camera", "Pinhole:image_from_camera"),
    ("/world/camera", "Pinhole:resolution"),
    ("/world/camera/rgb", "Image:buffer"),
    ("/world/camera/rgb", "Image:format"),
    ("/world/camera/depth", "DepthImage:buffer"),
    ("/world/camera/depth", "DepthImage:format"),
    ("/world/camera/depth", "DepthImage:meter"),
    ("/world/camera/mask", "AnnotationContext:context"),
    ("/world/object", "Transform3D:translation"),
    ("/world/object", "Transform3D:quaternion"),
    ("/world/object", "TransformAxes3D:axis_length"),
    ("/render/rgb", "Image:buffer"),
    ("/timing/ms", "Scalars:scalars"),
    ("/status", "TextLog:text"),
]


def fail(msg: str) -> None:
    print(f"FAIL: {msg}")
    sys.exit(1)


def first_value(chunks, entity: str, component: str):
    """The first instance of the first non-null row of `component` on `entity` (as a Python
    object; each row holds a batch of instances), with the row's frame."""
    for ch in chunks:
        if ch.entity_path != entity:
            continue
        rb = ch.to_record_batch()
        if component not in rb.schema.names:
            continue
        col = rb.column(component)
        frames = rb.column("frame").to_pylist() if "frame" in rb.schema.names else [None] * len(col)
        for i in range(len(col)):
            if col[i].is_valid and len(col[i].as_py()) > 0:
                return col[i].as_py()[0], frames[i]
    fail(f"no value for {entity} {component}")
    return None, None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd")
    ap.add_argument("--frames", type=int, default=None, help="expected number of frames")
    args = ap.parse_args()

    print(f"rerun-sdk {rr.__version__}")
    reader = rr.experimental.RrdReader(args.rrd)
    recs = reader.recordings()
    print(f"recordings: {recs}")
    if len(recs) != 1 or recs[0].application_id != "sixdope":
        fail("expected exactly one recording with application id 'sixdope'")

    store = reader.stream().collect()
    print(store.summary())
    schema = store.schema()
    print("archetypes:", ", ".join(a.removeprefix("rerun.archetypes.") for a in schema.archetypes()))
    print("timelines:", [c.name for c in schema.index_columns()])
    if "frame" not in [c.name for c in schema.index_columns()]:
        fail("no 'frame' timeline")

    for entity, component in EXPECTED:
        if schema.column_for(entity, component) is None:
            fail(f"missing column {entity} {component}")
    kfs = sorted(e for e in schema.entity_paths() if e.startswith("/world/object/keyframes/"))
    if not kfs or any(schema.column_for(e, "Pinhole:image_from_camera") is None for e in kfs):
        fail("no keyframe pinholes under /world/object/keyframes")
    psets = sorted(e for e in schema.entity_paths() if e.startswith("/world/object/points/"))
    if not psets or any(schema.column_for(e, "Points3D:positions") is None for e in psets):
        fail("no Points3D under /world/object/points")
    print(f"all {len(EXPECTED)} expected columns present; keyframes: {[k.rsplit('/', 1)[1] for k in kfs]}")

    chunks = list(reader.stream())
    frames_of = defaultdict(set)
    for ch in chunks:
        rb = ch.to_record_batch()
        if "frame" in rb.schema.names:
            frames_of[ch.entity_path].update(rb.column("frame").to_pylist())
    rgb_frames = sorted(frames_of["/world/camera/rgb"])
    print(f"/world/camera/rgb frames: {rgb_frames}")
    if args.frames is not None and rgb_frames != list(range(args.frames)):
        fail(f"expected frames 0..{args.frames - 1}")
    for e in ["/world/camera/depth", "/world/object", "/timing/ms"]:
        if sorted(frames_of[e]) != rgb_frames:
            fail(f"{e} frames {sorted(frames_of[e])} differ from the images'")
    # The field's render is logged when a new model arrives: every frame in the smoke example,
    # only at the frames where a training round finished in a tracking run.
    render_frames = sorted(frames_of["/render/rgb"])
    if not render_frames or not set(render_frames) <= set(rgb_frames):
        fail(f"/render/rgb frames {render_frames} are not a non-empty subset of the images'")
    print(f"/render/rgb frames: {render_frames}")

    # Decode frame 0: sizes must agree with the pinhole, the depth must be metric and consistent
    # with the logged object translation (the synthetic object sits ~0.65 m in front).
    (w, h), _ = first_value(chunks, "/world/camera", "Pinhole:resolution")
    w, h = int(w), int(h)
    buf, f_rgb = first_value(chunks, "/world/camera/rgb", "Image:buffer")
    if len(buf) != w * h * 3:
        fail(f"rgb buffer {len(buf)} B for {w}x{h}")
    dbuf, _ = first_value(chunks, "/world/camera/depth", "DepthImage:buffer")
    if len(dbuf) != w * h * 4:
        fail(f"depth buffer {len(dbuf)} B for {w}x{h} f32")
    depth = struct.unpack(f"<{w * h}f", bytes(dbuf))
    if schema.column_for("/world/camera/mask", "SegmentationImage:buffer") is not None:
        mbuf, _ = first_value(chunks, "/world/camera/mask", "SegmentationImage:buffer")
        if len(mbuf) != w * h:
            fail(f"mask buffer {len(mbuf)} B for {w}x{h} u8")
    else:
        print("no masks logged: using the whole depth image")
        mbuf = [1] * (w * h)
    on = [depth[i] for i in range(w * h) if mbuf[i] == 1 and depth[i] > 0]
    if not on:
        fail("no valid depth inside the mask")
    on.sort()
    med = on[len(on) // 2]
    t, _ = first_value(chunks, "/world/object", "Transform3D:translation")
    q, _ = first_value(chunks, "/world/object", "Transform3D:quaternion")
    qn = sum(v * v for v in q) ** 0.5
    print(
        f"frame {f_rgb}: {w}x{h}, mask {sum(mbuf)} px, median masked depth {med:.3f} m, "
        f"object t = [{t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}] m, |q| = {qn:.6f}"
    )
    if abs(qn - 1.0) > 1e-4:
        fail("quaternion not unit")
    if abs(med - t[2]) > 0.25:
        fail("masked depth far from the object's logged depth")
    for e in psets:
        npts = sum(
            len(rb.column("Points3D:positions")[i].as_py() or [])
            for ch in chunks
            if ch.entity_path == e
            for rb in [ch.to_record_batch()]
            if "Points3D:positions" in rb.schema.names
            for i in range(rb.num_rows)
        )
        print(f"{e}: {npts} points over all frames")
        if npts == 0:
            fail(f"{e} holds no points")
    text, _ = first_value(chunks, "/status", "TextLog:text")
    ms, _ = first_value(chunks, "/timing/ms", "Scalars:scalars")
    print(f"status[0] = {text!r}, timing[0] = {ms} ms")
    print("OK")


if __name__ == "__main__":
    main()
