"""``noe terrain``: make, import, inspect and mesh terrains.

    noe terrain generate --out T.tif                    # the embedded default terrain
    noe terrain generate --out T.tif --seed 7 --size-m 400 --relief-m 40 --resolution-m 2
    noe terrain generate --out big.tif --seed 7 --size-m 30000 --relief-m 840 --resolution-m 30 --feature-m 6000
    noe terrain import dem.tif --out T.tif              # true size, the source's CRS (degrees -> UTM)
    noe terrain import srtm.tif --out T.tif --bbox -84.3,36.5,-84.2,36.6 --resolution-m 30
    noe terrain import dem.tif --out T.tif --crs EPSG:32616 --vertical-datum EGM96
    noe terrain import dem.tif --out T.tif --size-m 820 --relief-m 60 --resolution-m 1   # the paper's scale model
    noe terrain import heights.npy --source-resolution-m 5 --out T.npz --size-m 600
    noe terrain info T.tif                              # JSON on stdout: grid, CRS, bounds in lon/lat
    noe terrain mesh T.tif --out T.glb --max-faces 200000

Files are GeoTIFF (.tif), .npy or .npz, chosen by suffix; every write is atomic.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("terrain", help="generate, import, inspect and mesh terrains")
    sub = parser.add_subparsers(dest="terrain_command", required=True, metavar="ACTION")

    gen = sub.add_parser("generate", help="a seeded procedural terrain (no --seed: the embedded default)")
    gen.add_argument("--out", required=True, type=Path, help="output file: .tif, .npy or .npz")
    gen.add_argument("--seed", type=int, default=None, help="noise seed (default: the default terrain's)")
    gen.add_argument("--size-m", type=float, default=820.0, help="extent along x and y (default 820)")
    gen.add_argument("--relief-m", type=float, default=60.0, help="lowest to highest node (default 60)")
    gen.add_argument("--resolution-m", type=float, default=1.0, help="grid spacing (default 1)")
    gen.add_argument("--feature-m", type=float, default=360.0,
                     help="wavelength of the largest hills (default 360, the paper's scale; true-size country: "
                          "kilometres)")
    gen.set_defaults(func=run_generate)

    imp = sub.add_parser("import", help="a real DEM (GeoTIFF, .npy, .npz) at its true size, geo-referenced")
    imp.add_argument("dem", type=Path, help="input DEM")
    imp.add_argument("--out", required=True, type=Path, help="output file: .tif, .npy or .npz")
    imp.add_argument("--crs", default=None, metavar="EPSG:N",
                     help="project to this CRS (default: a projected source keeps its own, one in degrees goes "
                          "to its UTM zone)")
    imp.add_argument("--bbox", type=_bbox, default=None, metavar="W,S,E,N",
                     help="crop to this box (lon/lat degrees unless --bbox-crs source); only it is read")
    imp.add_argument("--bbox-crs", choices=("lonlat", "source"), default="lonlat",
                     help="what --bbox is in: WGS84 lon/lat (default) or the source file's own CRS")
    imp.add_argument("--resolution-m", type=float, default=None,
                     help="output grid spacing (default: the source's, in metres)")
    imp.add_argument("--vertical-datum", default=None, metavar="NAME",
                     help="what the heights are above (default: what the file says, else unknown)")
    imp.add_argument("--size-m", type=float, default=None,
                     help="rescale: longer side in metres (drops the geo-reference)")
    imp.add_argument("--relief-m", type=float, default=None,
                     help="rescale: heights to [0, RELIEF] (drops the geo-reference)")
    imp.add_argument("--source-resolution-m", type=float, default=1.0,
                     help="grid spacing of a .npy input, which stores none (default 1)")
    imp.set_defaults(func=run_import)

    info = sub.add_parser("info", help="JSON summary of a terrain file on stdout")
    info.add_argument("terrain", type=Path)
    info.set_defaults(func=run_info)

    mesh = sub.add_parser("mesh", help="a coloured triangle mesh for display (GLB, PLY, OBJ)")
    mesh.add_argument("terrain", type=Path)
    mesh.add_argument("--out", required=True, type=Path, help="output mesh: .glb, .ply or .obj")
    mesh.add_argument("--max-faces", type=int, default=None, help="face budget (default: every grid cell)")
    mesh.set_defaults(func=run_mesh)


def _bbox(text: str) -> tuple[float, float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"a bbox is W,S,E,N (four numbers), got {text!r}")
    return values


def _summary(emap) -> dict:
    from .io import terrain_id

    sx, sy = emap.size_m
    out = {
        "size_m": [sx, sy],
        "resolution_m": emap.resolution_m,
        "z_min": emap.z_min,
        "z_max": emap.z_max,
        "z_mean": emap.z_mean,
        "shape": list(emap.shape),
        "terrain_id": terrain_id(emap),
    }
    none = {"crs": None, "crs_name": None, "origin": None, "bounds_lonlat": None, "vertical_datum": None,
            "nodata_filled": None}
    return out | (none if emap.geo is None else emap.geo.summary(emap.size_m))


def _report(verb: str, emap, out: Path) -> None:
    s = _summary(emap)
    place = ""
    if s["crs"] is not None:
        w, south, e, n = s["bounds_lonlat"]
        place = f", {s['crs']} lon {w:.4f}..{e:.4f} lat {south:.4f}..{n:.4f}, heights above {s['vertical_datum']}"
    print(
        f"noe terrain: {verb} {out}: {s['size_m'][0]:g} m x {s['size_m'][1]:g} m at {s['resolution_m']:g} m, "
        f"z {s['z_min']:.2f}..{s['z_max']:.2f} m (mean {s['z_mean']:.2f}){place}, id {s['terrain_id']}",
        file=sys.stderr,
    )


def _check_out(out: Path) -> None:
    """Fail on a bad output name before any work is done."""
    from .io import terrain_suffix

    terrain_suffix(out)


def run_generate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .generation import DEFAULT_SEED, generate_terrain
    from .io import save_terrain

    _check_out(args.out)
    seed = DEFAULT_SEED if args.seed is None else args.seed
    with tqdm(total=2, desc="terrain", unit="step", file=sys.stderr, delay=1.0) as bar:
        bar.set_postfix_str(f"generating seed {seed}", refresh=False)
        emap = generate_terrain(seed, args.size_m, args.relief_m, args.resolution_m, args.feature_m)
        bar.update()
        bar.set_postfix_str(f"writing {args.out.name}", refresh=False)
        save_terrain(emap, args.out)
        bar.update()
    _report("wrote", emap, args.out)
    return 0


def run_import(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .io import import_dem, rescale_terrain, save_terrain

    _check_out(args.out)
    with tqdm(total=3, desc="import", unit="step", file=sys.stderr, delay=1.0) as bar:
        bar.set_postfix_str(f"reading {args.dem.name}", refresh=False)
        rescaled = args.size_m is not None or args.relief_m is not None
        # a scale model takes --resolution-m after rescaling; the true-size map, on import
        source = import_dem(args.dem, crs=args.crs, bbox=args.bbox, bbox_crs=args.bbox_crs,
                            resolution_m=None if rescaled else args.resolution_m,
                            vertical_datum=args.vertical_datum, source_resolution_m=args.source_resolution_m)
        bar.update()
        bar.set_postfix_str("rescaling", refresh=False)
        emap = source
        if rescaled:
            emap = rescale_terrain(source, size_m=args.size_m, relief_m=args.relief_m, resolution_m=args.resolution_m)
        bar.update()
        bar.set_postfix_str(f"writing {args.out.name}", refresh=False)
        save_terrain(emap, args.out)
        bar.update()
    for note in _import_notes(source, rescaled, args):
        print(f"noe terrain: {note}", file=sys.stderr)
    _report("wrote", emap, args.out)
    return 0


def _import_notes(source, rescaled: bool, args: argparse.Namespace) -> list[str]:
    """What a user should know about an import: what was filled, what is unknown, what was dropped."""
    sx, sy = source.size_m
    notes = [f"read {args.dem}: {sx:g} m x {sy:g} m at {source.resolution_m:g} m"]
    geo = source.geo
    if geo is None:
        notes.append("the source has no CRS: the map is in a local metric frame, with no lon/lat")
        return notes
    if geo.nodata_filled:
        share = 100.0 * geo.nodata_filled / source.elevations.size
        notes.append(f"{geo.nodata_filled:,} nodes ({share:.1f} %) had no height in the source (nodata, or outside "
                     "its footprint after projection): filled from the nearest valid node")
    if geo.vertical_datum == "unknown":
        notes.append("vertical datum unknown (the file does not say): heights are as the file gives them; "
                     "name it with --vertical-datum")
    if rescaled:
        notes.append("rescaled (--size-m / --relief-m): the map is a scale model, no longer geo-referenced")
    elif args.out.suffix.lower() == ".npy":
        notes.append(".npy holds heights only: the geo-reference is not written (use .tif or .npz)")
    return notes


def run_info(args: argparse.Namespace) -> int:
    from .io import load_terrain

    emap = load_terrain(args.terrain)
    print(json.dumps(_summary(emap)))
    _report("read", emap, args.terrain)
    return 0


def run_mesh(args: argparse.Namespace) -> int:
    from .io import load_terrain
    from .mesh import export_mesh, terrain_mesh

    emap = load_terrain(args.terrain)
    mesh = terrain_mesh(emap, max_faces=args.max_faces)
    export_mesh(mesh, args.out)
    print(f"noe terrain: wrote {args.out}: {len(mesh.faces):,} faces, {len(mesh.vertices):,} vertices", file=sys.stderr)
    return 0
