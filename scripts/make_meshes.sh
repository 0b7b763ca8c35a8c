#!/usr/bin/env bash
# Regenerates the shipped meshes of data/meshes/ from SOFA's liver surface (liver.vtk in the
# folder $LIVER_DIR, default tests/data/sofa/ of this repository; origin and licence:
# tests/data/sofa/NOTICE and data/meshes/NOTICE) with the isoneedle CLI, which drives Debian's
# gmsh 4.8.4 (apt install gmsh).
# Usage: [LIVER_DIR=dir] scripts/make_meshes.sh [path/to/isoneedle]     (default: build/host/isoneedle)
# All coordinates stay in millimetres, the unit of liver.vtk; scenarios declare `unit: mm`.
# Records every command and its report in data/meshes/make_meshes.log. See docs/meshes.md.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
cli="${1:-$here/build/host/isoneedle}"
liver_dir="${LIVER_DIR:-$here/tests/data/sofa}"
if [[ ! -f "$liver_dir/liver.vtk" ]]; then
  echo "make_meshes.sh: $liver_dir/liver.vtk not found." >&2
  echo "usage: [LIVER_DIR=dir-with-SOFA-liver.vtk] $0 [path/to/isoneedle]  (default LIVER_DIR: tests/data/sofa)" >&2
  exit 2
fi
out="$here/data/meshes"
mkdir -p "$out"
log="$out/make_meshes.log"
: > "$log"
run() {
  echo "\$ isoneedle ${*}" | sed "s|$here/||g; s|$liver_dir|\$LIVER_DIR|g" >> "$log"
  "$cli" "$@" | sed "s|$here/||g; s|$liver_dir|\$LIVER_DIR|g" | tee -a "$log"
}
surface="$liver_dir/liver.vtk"
# Liver volumes: largest shell of liver.vtk, flipped outward, re-meshed by gmsh. Feature angle 90
# degrees: at 40 degrees gmsh's coarse surface re-meshes (size >= 25 mm) overlap and fail.
for n in 500 1000 1500 2000 5000 10000; do
  run mesh make "$surface" --vertices "$n" --out "$out/liver_$n.msh" --unit mm --feature-angle 90 --seed 1
done
# Gel block for the curved-trajectory experiment: 100 x 60 x 60 mm, x from the insertion face 0 to 100.
run mesh box --lo 0,-30,-30 --hi 100,30,30 --vertices 2000 --out "$out/gel_block.msh" --unit mm --seed 1
# Skin patch over the liver's +y side (SOFA's "up"), 35 x 28 grid = 1836 triangles, 10 mm above the liver.
run mesh skin "$surface" --out "$out/skin_patch.msh" --side 0,1,0 --cells-u 34 --cells-v 27 --offset 10 --margin 10
for f in "$out"/*.msh; do run mesh info "$f"; done
