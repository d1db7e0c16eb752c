"""``python -m core reproject``: a rail mask from geometry, not from pixels (0/1 PNG).

Two ways in:
    --scene NAME.json             a scene record of ``python -m core data synth``: its camera and
                                  tracks are rebuilt and rasterised (no rendering). Where
                                  NAME_mask.png lies beside it, the IoU against it is printed (the
                                  renderer's mask also drops pixels hidden by objects).
    --camera CAM --track TRACK    a calibration (.toml / .json / .yaml / .xml, or a preset name)
                                  and a track map (.csv in metres or .geojson in lon/lat) seen
                                  from --pose (default: the map's first point, heading along it).

--pitch / --yaw / --roll / --height override the camera's mounting; --overlay IMAGE writes the
mask tinted over IMAGE to --overlay-out.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from core.cli import size_type

_size = size_type()


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reproject",
        help="rail mask from a scene record, or from a calibration + track map + pose",
        description=__doc__.splitlines()[0],
        epilog="\n".join(__doc__.splitlines()[2:]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    source = parser.add_argument_group("source (either --scene, or --camera with --track)")
    source.add_argument("--scene", type=Path, help="NAME.json written by `core data synth`")
    source.add_argument(
        "--camera",
        help="calibration file (.toml, .json, .yaml/.yml/.xml from cv2.FileStorage) or a preset "
        "name (see --list-presets)",
    )
    source.add_argument("--track", type=Path, help="track map: .csv (x_m,y_m) or .geojson")
    source.add_argument(
        "--pose",
        help="LAT,LON,HEADING for a GeoJSON map (heading clockwise from north), X,Y,HEADING for a "
        "CSV map (heading clockwise from +y); default: the first point, heading along the line",
    )
    source.add_argument("--gauge", type=float, default=None, help="track gauge, m (1.435)")
    source.add_argument("--rail-head", type=float, default=None, help="rail head width, m (0.07)")
    source.add_argument(
        "--allow-ignored-distortion",
        action="store_true",
        help="only warn when the calibration has distortion terms beyond k1, k2 that matter",
    )
    source.add_argument("--list-presets", action="store_true", help="list camera presets, exit")
    mounting = parser.add_argument_group("camera mounting overrides")
    mounting.add_argument("--pitch", type=float, default=None, help="degrees, positive looks down")
    mounting.add_argument("--yaw", type=float, default=None, help="degrees, positive looks right")
    mounting.add_argument("--roll", type=float, default=None, help="degrees about the optical axis")
    mounting.add_argument("--height", type=float, default=None, help="metres above the rail top")
    parser.add_argument("--out", type=Path, help="output mask PNG (values 0/1)")
    parser.add_argument(
        "--size",
        type=_size,
        default=None,
        help="WxH of the mask (default: the overlay image's size, else the camera's frame)",
    )
    parser.add_argument("--overlay", type=Path, help="image to tint the mask onto")
    parser.add_argument("--overlay-out", type=Path, help="where to write the overlay PNG")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from core import viz
    from core.geometry.calibration import PRESETS
    from core.io.images import read_image, read_mask, write_png

    if args.list_presets:
        for name, camera in PRESETS.items():
            print(f"{name}: {camera}")
        return 0
    _check_arguments(args)
    if args.scene is not None:
        camera, tracks = _from_scene(args.scene)
    else:
        camera, tracks = _from_map(args)
    overrides = {
        field: value
        for field, value in (
            ("pitch_deg", args.pitch),
            ("yaw_deg", args.yaw),
            ("roll_deg", args.roll),
            ("height_m", args.height),
        )
        if value is not None
    }
    camera = replace(camera, **overrides)

    image = None if args.overlay is None else read_image(args.overlay)
    size = args.size
    if size is None:
        size = (camera.width, camera.height) if image is None else image.shape[1::-1]
    if image is not None and tuple(image.shape[1::-1]) != tuple(size):
        raise ValueError(
            f"--overlay {args.overlay} is {image.shape[1]}x{image.shape[0]} but the mask is "
            f"{size[0]}x{size[1]}: leave out --size or give the image's size"
        )
    if abs(size[0] / size[1] - camera.width / camera.height) > 0.01 * camera.width / camera.height:
        print(
            f"warning: {size[0]}x{size[1]} has another aspect ratio than the camera's "
            f"{camera.width}x{camera.height}; the frame is stretched to fit",
            file=sys.stderr,
        )
    from core.geometry.trackmap import reproject

    mask = reproject(camera, tracks, size)
    write_png(args.out, mask)
    summary = f"{args.out}: {int(mask.sum())} rail pixels of {mask.size} ({mask.mean():.1%})"
    if args.scene is not None:
        rendered = args.scene.with_name(f"{args.scene.stem}_mask.png")
        if rendered.is_file():
            truth = read_mask(rendered) > 0
            if truth.shape == mask.shape:
                union = int((truth | (mask > 0)).sum())
                iou = (truth & (mask > 0)).sum() / union if union else 1.0
                summary += f"; IoU against {rendered.name}: {iou:.4f}"
    if image is not None:
        write_png(args.overlay_out, viz.mask_overlay(image, mask, opacity=0.45))
        summary += f"; overlay {args.overlay_out}"
    print(summary)
    return 0


def _check_arguments(args: argparse.Namespace) -> None:
    if args.out is None:
        raise ValueError("--out MASK.png is required")
    if args.scene is not None:
        extra = [
            flag
            for flag, value in (
                ("--camera", args.camera),
                ("--track", args.track),
                ("--pose", args.pose),
                ("--gauge", args.gauge),
                ("--rail-head", args.rail_head),
            )
            if value is not None
        ]
        if extra:
            raise ValueError(f"--scene brings its own camera and tracks; drop {' '.join(extra)}")
    elif args.camera is None or args.track is None:
        raise ValueError("give --scene NAME.json, or both --camera CAM and --track TRACK")
    if (args.overlay is None) != (args.overlay_out is None):
        raise ValueError("--overlay IMAGE and --overlay-out PNG go together")


def _from_scene(path: Path):
    import json

    from core.world.scene import SceneSpec, build_tracks

    if not path.is_file():
        raise FileNotFoundError(f"no scene record {path}")
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not a JSON scene record ({err})") from None
    if isinstance(record, dict) and "scene" in record:
        record = record["scene"]  # NAME.json of `data synth`: {"scene", "pairs", "crops"}
    if not isinstance(record, dict):
        raise ValueError(f"{path}: expected a scene record object")
    try:
        spec = SceneSpec.from_json(record)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: not a SceneSpec record ({err})") from None
    return spec.camera, build_tracks(spec)


def _from_map(args: argparse.Namespace):
    from core.geometry.calibration import PRESETS, read_camera
    from core.geometry.trackmap import parse_pose, read_track_map, tracks_ahead

    if Path(args.camera).is_file():
        camera = read_camera(args.camera, allow_ignored=args.allow_ignored_distortion)
    elif args.camera in PRESETS:
        camera = PRESETS[args.camera]
    else:
        raise FileNotFoundError(
            f"no calibration file {args.camera}, and no preset of that name (presets: "
            f"{', '.join(PRESETS)})"
        )
    track_map = read_track_map(args.track)
    if args.pose is None:
        pose = track_map.default_pose()
    else:
        pose = parse_pose(args.pose, geographic=track_map.geographic)
    dimensions = {}
    if args.gauge is not None:
        dimensions["gauge_m"] = args.gauge
    if args.rail_head is not None:
        dimensions["rail_head_m"] = args.rail_head
    tracks = tracks_ahead(track_map, pose, **dimensions)
    if not tracks:
        print("warning: no part of the track map lies near the pose", file=sys.stderr)
    return camera, tracks
