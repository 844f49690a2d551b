"""``aarmvs mesh OUT -o MESH.ply``: a trimmed screened-Poisson mesh of a fused cloud."""

from __future__ import annotations

import argparse

from aarmvs.cli._common import add_command


def register(subparsers) -> None:
    from aarmvs.mesh.options import MeshOptions

    defaults = MeshOptions()
    parser = add_command(
        subparsers, "mesh", "a surface mesh (screened Poisson, trimmed, coloured) of a fused cloud",
        description="Meshes OUT/fused.ply (or a PLY with normals) by screened Poisson reconstruction (Open3D), "
        "removes the low-density and far-from-the-points parts Poisson adds, and writes PLY or OBJ with vertex "
        "colours.",
    )
    parser.add_argument("folder", metavar="OUT", help="output folder of `aarmvs reconstruct` (or a PLY with normals)")
    parser.add_argument("-o", "--output", required=True, metavar="MESH", help="mesh file to write (.ply or .obj)")
    parser.add_argument("--depth", type=int, default=defaults.depth, help="Poisson octree depth")
    parser.add_argument("--trim", type=float, default=defaults.trim,
                        help="share of lowest-density vertices removed (0 keeps all)")
    parser.add_argument("--max-spacing", type=float, default=defaults.max_spacing,
                        help="remove faces farther than this many median point spacings from the points (0: off)")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import time

    from aarmvs.mesh.options import MeshOptions
    from aarmvs.mesh.poisson import mesh_reconstruction

    options = MeshOptions(depth=args.depth, trim=args.trim, max_spacing=args.max_spacing)  # checked by the command
    start = time.perf_counter()
    stats = mesh_reconstruction(args.folder, args.output, options, show_progress=not args.quiet)
    print(f"wrote {args.output}: {stats.vertices:,} vertices, {stats.faces:,} faces in "
          f"{time.perf_counter() - start:.1f} s (trimmed {stats.removed_by_density:,} low-density and "
          f"{stats.removed_by_distance:,} far vertices)")
    print("  MeshLab, CloudCompare, Blender and Open3D open it")
    return 0
