#!/usr/bin/python3
"""ctest python_packages_install: client/python, models/python and sim
install offline as packages and work from the installed copies alone.

In a temporary folder: a venv with Debian's packages (--system-site-packages,
where grpcio, protobuf, numpy and torch come from), one `pip install
--no-build-isolation --no-index` of copies of the three folders (setuptools
builds in the source tree; the copies keep the checkout clean), then, from
a folder outside the checkout, with PYTHONPATH holding only the test helpers
(tests/testing) and never a package's source folder:

- each package's version (the C++ project's) and location (the venv);
- client/python/examples/sim_loop.py against a gcvla_server on a free port;
- the gcvla-eval console script (the expert, no server);
- FROM_THE_VENV, Python suites that cover each package's modules, run by
  the venv's python.

    GCVLA_SERVER_BINARY=build/server/gcvla_server \\
    GCVLA_MODEL_BINARY=build/models/gcvla-model \\
    GCVLA_CLIENT_BINARY=build/client/gcvla_client PYTHONPATH=tests/testing \\
    /usr/bin/python3 tests/python/check_package_install.py \\
        --expected_version 0.1.0
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

from gcvla_testing.processes import ServerProcess

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
PACKAGES = ("client/python", "models/python", "sim")
# The installed modules whose version and location are checked.
MODULES = ("gcvla_client", "gcvla_client._proto.policy_pb2", "gcvla_ref",
           "gcvla_ref.rollouts", "gcvla_sim", "gcvla_sim.train")
# The suites run from the venv: for each package, those that import its
# modules most broadly (the client and its executor against a server; the
# reference's export, Stage 4 and the rollout-log reader; the simulator,
# its MuJoCo world and the RTC evaluation; the golden rules of both). Not
# every suite: all of them again from the venv took over 480 s at a load
# average of 12, and the others test the server more than the packages;
# every suite runs from the tree as its own ctest entry.
FROM_THE_VENV = ("test_client.py", "test_realtime_executor.py",
                 "test_golden_client_rules.py", "test_export.py",
                 "test_stage4.py", "test_golden_rollout_log.py",
                 "test_sim.py", "test_mujoco_world.py", "test_rtc_eval.py")
EPISODES = 2
MAX_STEPS = 6


def run(cmd, what, timeout_s, cwd=None, env=None):
    """-> stdout; exits naming the step and quoting its output on failure."""
    start = time.monotonic()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout_s)
    if proc.returncode != 0:
        sys.exit(f"FAILED: {what} exited with {proc.returncode}\n"
                 f"$ {' '.join(cmd)}\n{proc.stdout}{proc.stderr}")
    print(f"ok: {what} ({time.monotonic() - start:.1f} s)")
    return proc.stdout


def clean_env():
    """The caller's environment without what would reach into the tree or
    let pip read a config that names an index; PYTHONPATH is the test
    helpers only (tests/testing: gcvla_testing, never a package)."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTHON", "PIP_"))}
    env["PIP_CONFIG_FILE"] = os.devnull
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env["PYTHONPATH"] = os.path.join(REPO, "tests", "testing")
    return env


def install(work, env):
    """-> (venv, its python), with the three packages installed (not
    editable)."""
    sources = []
    for package in PACKAGES:
        source = os.path.join(work, package.replace("/", "-"))
        shutil.copytree(os.path.join(REPO, package), source,
                        ignore=shutil.ignore_patterns(
                            "build", "*.egg-info", "__pycache__"))
        sources.append(source)
    venv = os.path.join(work, "venv")
    run(["/usr/bin/python3", "-m", "venv", "--system-site-packages", venv],
        "python3 -m venv --system-site-packages", 120, env=env)
    python = os.path.join(venv, "bin", "python")
    run([python, "-m", "pip", "install", "--no-build-isolation", "--no-index",
         "--no-cache-dir", "--disable-pip-version-check"] + sources,
        "pip install --no-build-isolation --no-index " + " ".join(PACKAGES),
        300, env=env)
    return venv, python


def check_imports(venv, python, outside, env, expected_version):
    probe = ("import importlib, json, sys; print(json.dumps({m: ["
             "getattr(importlib.import_module(m), '__version__', None), "
             "importlib.import_module(m).__file__] for m in sys.argv[1:]}))")
    found = json.loads(run([python, "-c", probe, *MODULES],
                           "import the packages from outside the tree", 120,
                           cwd=outside, env=env))
    problems = []
    for module, (version, path) in found.items():
        if "." not in module and version != expected_version:
            problems.append(f"{module}.__version__ is {version!r}, expected "
                            f"{expected_version!r} (CMakeLists.txt project "
                            f"VERSION)")
        path = os.path.realpath(path)
        if not path.startswith(os.path.realpath(venv) + os.sep):
            problems.append(f"{module} imported from {path}, not from the "
                            f"venv {venv}")
    if problems:
        sys.exit("FAILED: " + "; ".join(problems))
    print(f"ok: {', '.join(MODULES)} {expected_version} from {venv}")


def check_sim_loop(python, work, outside, env):
    server = ServerProcess(os.environ["GCVLA_SERVER_BINARY"],
                           ["--intra_op_threads", "1"], work)
    try:
        # -I: no PYTHONPATH at all, and not the script's folder either.
        out = run([python, "-I", os.path.join(REPO, "client", "python",
                                              "examples", "sim_loop.py"),
                   "--address", server.address, "--episodes", str(EPISODES),
                   "--max_steps", str(MAX_STEPS), "--actions_per_chunk", "3",
                   "--quiet"], "examples/sim_loop.py from the venv", 180,
                  cwd=outside, env=env)
    finally:
        server.stop()
    rows = re.findall(r"^\s+(\d+)\s+(\d+)\s+(\d+)\s+(True|False)\s", out,
                      re.MULTILINE)
    total = re.search(r"^total: (\d+) steps", out, re.MULTILINE)
    steps = sum(int(r[1]) for r in rows)
    if (len(rows) != EPISODES or not total or int(total.group(1)) != steps
            or not 0 < steps <= EPISODES * MAX_STEPS
            or any(int(r[2]) < 1 for r in rows)):
        sys.exit(f"FAILED: expected {EPISODES} episodes of 1..{MAX_STEPS} "
                 f"steps with >= 1 replan each and a matching total, got:\n"
                 f"{out}")
    print(f"ok: {EPISODES} episodes, {steps} steps, replans "
          f"{[int(r[2]) for r in rows]}")


def check_console_script(venv, outside, env):
    """gcvla-eval, the sim's console script: the expert solves the clutter
    suite's 2 x 3 episodes (no server)."""
    out = os.path.join(outside, "expert.json")
    run([os.path.join(venv, "bin", "gcvla-eval"), "--expert", "--suites",
         "clutter", "--initial_states", "2", "--quiet", "--out", out],
        "gcvla-eval --expert from the venv", 120, cwd=outside, env=env)
    with open(out) as f:
        cell = json.load(f)["table"]["mean_over_suites"]["cells"]["expert"]
    if cell["successes"] != 6:
        sys.exit(f"FAILED: gcvla-eval --expert solved {cell}, expected 6 of "
                 "6 episodes")
    print("ok: gcvla-eval --expert: 6 of 6")


def check_suites(python, outside, env):
    """The suites with the venv's python; pytest puts tests/python itself
    (the files' folder, no package there) on sys.path. The MuJoCo world's
    suite also needs its compiled module (GCVLA_MUJOCO_MODULE_DIR, which
    ctest sets where the build has it); without one it is left out, as
    ctest leaves out python_mujoco_world."""
    suites = list(FROM_THE_VENV)
    module_dir = os.environ.get("GCVLA_MUJOCO_MODULE_DIR")
    if module_dir:
        env = dict(env, PYTHONPATH=module_dir + os.pathsep + env["PYTHONPATH"])
    else:
        suites.remove("test_mujoco_world.py")
    run([python, "-m", "pytest", "-q", "-p", "no:cacheprovider"] +
        [os.path.join(HERE, suite) for suite in suites],
        f"pytest {' '.join(suites)} from the venv", 480, cwd=outside,
        env=env)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--expected_version", required=True)
    p.add_argument("--keep", action="store_true",
                   help="leave the temporary folder (venv, logs) behind")
    args = p.parse_args(argv)
    for binary in ("GCVLA_SERVER_BINARY", "GCVLA_MODEL_BINARY",
                   "GCVLA_CLIENT_BINARY"):
        if not os.environ.get(binary):
            sys.exit(f"FAILED: {binary} is not set (ctest sets it)")
    work = tempfile.mkdtemp(prefix="gcvla_pkg_")
    try:
        outside = os.path.join(work, "elsewhere")
        os.mkdir(outside)
        env = clean_env()
        venv, python = install(work, env)
        check_imports(venv, python, outside, env, args.expected_version)
        check_sim_loop(python, work, outside, env)
        check_console_script(venv, outside, env)
        check_suites(python, outside, env)
    finally:
        if args.keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
