"""``aarmvs mesh OUT -o MESH.ply``: a trimmed screened-Poisson mesh of a fused cloud."""

from __future__ import annotations

import argparse

from aarmvs.cli._common import add_command
from aarmvs.cli._options import add_option_flags, given_options
from aarmvs.mesh.options import MeshOptions


def register(subparsers) -> None:
    parser = add_command(
        subparsers, "mesh", "a surface mesh (screened Poisson, trimmed, coloured) of a fused cloud",
        description="Meshes OUT/fused.ply (or a PLY with normals) by screened Poisson reconstruction (Open3D), "
        "removes the low-density and far-from-the-points parts Poisson adds, and writes PLY or OBJ with vertex "
        "colours.",
    )
    parser.add_argument("folder", metavar="OUT", help="output folder of `aarmvs reconstruct` (or a PLY with normals)")
    parser.add_argument("-o", "--output", required=True, metavar="MESH", help="mesh file to write (.ply or .obj)")
    add_option_flags(parser, MeshOptions, base=MeshOptions())
    parser.add_argument("--keep-islands", dest="min_island", action="store_const", const=0.0,
                        default=argparse.SUPPRESS, help="keep every connected piece (the same as --min-island 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import time

    from aarmvs.mesh.poisson import mesh_reconstruction

    options = MeshOptions(**given_options(args, MeshOptions))  # validated once, by mesh_reconstruction
    start = time.perf_counter()
    stats = mesh_reconstruction(args.folder, args.output, options, show_progress=not args.quiet)
    print(f"wrote {args.output}: {stats.vertices:,} vertices, {stats.faces:,} faces in "
          f"{time.perf_counter() - start:.1f} s (trimmed {stats.removed_by_density:,} low-density and "
          f"{stats.removed_by_distance:,} far vertices; removed {stats.removed_pieces} of {stats.pieces} connected "
          f"pieces as small islands)")
    print("  MeshLab, CloudCompare, Blender and Open3D open it")
    return 0
