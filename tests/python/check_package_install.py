#!/usr/bin/python3
"""ctest python_client_package_installs: client/python installs as a
package and its example runs from the installed copy.

In a temporary folder: a venv with Debian's packages (--system-site-packages,
where grpcio, protobuf and numpy come from), `pip install --no-build-isolation
--no-index` of a copy of client/python (setuptools builds in the source
tree; the copy keeps the checkout clean), then, from a folder outside the
checkout and with `python -I` (no PYTHONPATH, no script folder on sys.path):
gcvla_client's version and location, and examples/sim_loop.py against a
gcvla_server on a free port.

    /usr/bin/python3 tests/python/check_package_install.py \\
        --server_binary build/server/gcvla_server --expected_version 0.1.0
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

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
CLIENT = os.path.join(REPO, "client", "python")
sys.path.insert(0, HERE)
from conftest import ServerProcess  # noqa: E402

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
    let pip read a config that names an index."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTHON", "PIP_"))}
    env["PIP_CONFIG_FILE"] = os.devnull
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def install(work, env):
    """-> the venv's python, with client/python installed (not editable)."""
    source = os.path.join(work, "client-python")
    shutil.copytree(CLIENT, source, ignore=shutil.ignore_patterns(
        "build", "*.egg-info", "__pycache__"))
    venv = os.path.join(work, "venv")
    run(["/usr/bin/python3", "-m", "venv", "--system-site-packages", venv],
        "python3 -m venv --system-site-packages", 120, env=env)
    python = os.path.join(venv, "bin", "python")
    run([python, "-m", "pip", "install", "--no-build-isolation", "--no-index",
         "--no-cache-dir", "--disable-pip-version-check", source],
        "pip install --no-build-isolation --no-index client/python", 240,
        env=env)
    return venv, python


def check_import(venv, python, outside, env, expected_version):
    probe = ("import json, gcvla_client, gcvla_client._proto.policy_pb2 as pb;"
             "print(json.dumps({'version': gcvla_client.__version__,"
             " 'package': gcvla_client.__file__, 'stubs': pb.__file__}))")
    found = json.loads(run([python, "-I", "-c", probe],
                           "import gcvla_client from outside the tree", 60,
                           cwd=outside, env=env))
    problems = []
    if found["version"] != expected_version:
        problems.append(f"gcvla_client.__version__ is {found['version']!r}, "
                        f"expected {expected_version!r} (CMakeLists.txt "
                        f"project VERSION)")
    for key in ("package", "stubs"):
        path = os.path.realpath(found[key])
        if not path.startswith(os.path.realpath(venv) + os.sep):
            problems.append(f"{key} imported from {path}, not from the venv "
                            f"{venv}")
    if problems:
        sys.exit("FAILED: " + "; ".join(problems))
    print(f"ok: gcvla_client {found['version']} from {found['package']}")


def check_sim_loop(python, server_binary, work, outside, env):
    server = ServerProcess(server_binary, ["--intra_op_threads", "1"], work)
    try:
        out = run([python, "-I", os.path.join(CLIENT, "examples",
                                              "sim_loop.py"),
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


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--server_binary", required=True)
    p.add_argument("--expected_version", required=True)
    p.add_argument("--keep", action="store_true",
                   help="leave the temporary folder (venv, logs) behind")
    args = p.parse_args(argv)
    server_binary = os.path.abspath(args.server_binary)
    work = tempfile.mkdtemp(prefix="gcvla_pkg_")
    try:
        outside = os.path.join(work, "elsewhere")
        os.mkdir(outside)
        env = clean_env()
        venv, python = install(work, env)
        check_import(venv, python, outside, env, args.expected_version)
        check_sim_loop(python, server_binary, work, outside, env)
    finally:
        if args.keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
