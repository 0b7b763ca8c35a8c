"""package.python_install: the Python package as `cmake --install` lays it out.

Usage (ctest passes these; python/CMakeLists.txt):
  python3 python_install_test.py --cmake CMAKE --build-dir BUILD --work-dir SCRATCH
      --configured-prefix CMAKE_INSTALL_PREFIX --configured-dir DIR --rule cmake/python_install_dir.py
      [--override]

1. The rule that chooses the folder (cmake/python_install_dir.py), applied to /usr/local by this
   interpreter, gives a folder the same interpreter searches: started plainly (no PYTHONPATH, no
   user site), its sys.path holds /usr/local/<that folder>, so an install into the default prefix
   is imported without PYTHONPATH.
2. The build chose that rule's folder for its own CMAKE_INSTALL_PREFIX (unless
   ISONEEDLE_PYTHON_INSTALL_DIR replaced it: --override).
3. `cmake --install` into a fresh prefix puts the package there: __init__.py, the extension, the
   stubs (_isoneedle.pyi, py.typed), study.py, plot.py and view.py.
4. A plain `python3 -s -c ...`, run outside the source tree with no PYTHONPATH but that folder of the
   fresh prefix, imports isoneedle from it (not from the build tree) and steps the installed
   quickstart scenario.
"""
import argparse
import glob
import json
import os
import shutil
import subprocess
import sys

CLEAN_ENV = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONUSERBASE", "PYTHONSTARTUP")}


def fail(message):
    print("FAIL: " + message, file=sys.stderr)
    sys.exit(1)


def run(command, **kwargs):
    r = subprocess.run(command, capture_output=True, text=True, **kwargs)
    if r.returncode != 0:
        fail(f"{' '.join(command)} exited with {r.returncode}:\n{r.stdout}\n{r.stderr}")
    return r.stdout


def main():
    parser = argparse.ArgumentParser()
    for option in ("--cmake", "--build-dir", "--work-dir", "--configured-prefix", "--configured-dir", "--rule"):
        parser.add_argument(option, required=True)
    parser.add_argument("--override", action="store_true")
    args = parser.parse_args()

    # 1. The rule for /usr/local against the interpreter's own search path.
    rule = lambda prefix: run([sys.executable, "-s", args.rule, prefix], env=CLEAN_ENV).strip()
    searched = json.loads(run([sys.executable, "-s", "-c", "import json, sys; print(json.dumps(sys.path))"],
                              env=CLEAN_ENV, cwd="/"))
    local = rule("/usr/local")
    under_local = [p for p in searched if p.startswith("/usr/local/")]
    if under_local:
        if os.path.join("/usr/local", local) not in searched:
            fail(f"the rule chose /usr/local/{local}, which {sys.executable} does not search: {searched}")
        print(f"1. prefix /usr/local -> {local}: searched by {sys.executable}")
    else:
        print(f"1. {sys.executable} searches nothing under /usr/local; the rule falls back to {local}")

    # 2. The build's choice.
    chosen = rule(args.configured_prefix)
    if args.override:
        print(f"2. ISONEEDLE_PYTHON_INSTALL_DIR={args.configured_dir} replaces the rule's {chosen}")
    elif chosen != args.configured_dir:
        fail(f"the build installs into {args.configured_dir}, the rule gives {chosen} for {args.configured_prefix}")
    else:
        print(f"2. the build installs into <prefix>/{args.configured_dir} (the rule for {args.configured_prefix})")

    # 3. A fresh install.
    prefix = os.path.join(args.work_dir, "prefix")
    shutil.rmtree(args.work_dir, ignore_errors=True)
    os.makedirs(args.work_dir)
    run([args.cmake, "--install", args.build_dir, "--prefix", prefix])
    site = args.configured_dir if os.path.isabs(args.configured_dir) else os.path.join(prefix, args.configured_dir)
    package = os.path.join(site, "isoneedle")
    for name in ("__init__.py", "_isoneedle.pyi", "py.typed", "study.py", "plot.py", "view.py"):
        if not os.path.isfile(os.path.join(package, name)):
            fail(f"the install has no {name} in {package}: {sorted(os.listdir(package)) if os.path.isdir(package) else 'no folder'}")
    if not glob.glob(os.path.join(package, "_isoneedle*.so")):
        fail(f"the install has no extension _isoneedle*.so in {package}")
    print(f"3. installed {sorted(os.listdir(package))} into {package}")

    # 4. Imported from there by a plain interpreter.
    scenario = os.path.join(prefix, "share", "isoneedle", "scenarios", "quickstart.jsonc")
    code = (
        "import os, sys, isoneedle\n"
        "assert os.path.realpath(isoneedle.__file__).startswith(os.path.realpath(sys.argv[1])), isoneedle.__file__\n"
        "s = isoneedle.load_scenario(sys.argv[2]).replace(duration=0.1)\n"
        "with isoneedle.ControlLoop(s, deadline_ms=1e9) as loop:\n"
        "    out = [loop.update(loop.time_step * (k + 1)) for k in range(3)][-1]\n"
        "print(isoneedle.__file__, isoneedle.__version__, out['step'])\n"
    )
    env = dict(CLEAN_ENV, PYTHONPATH=site, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = run([sys.executable, "-s", "-c", code, package, scenario], env=env, cwd=args.work_dir)
    if not out.strip().endswith(" 3"):
        fail("unexpected output: " + out)
    print("4. imported and stepped: " + out.strip())


if __name__ == "__main__":
    main()
