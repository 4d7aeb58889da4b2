"""deploy/docker/build.sh on the host, from the existing build directory
(GCVLA_BUILD_DIR and the binaries GCVLA_SERVER_BINARY, GCVLA_CLIENT_BINARY,
GCVLA_MODEL_BINARY; ctest deploy_image_stage).

Runs `build.sh --no-build --build-dir DIR --out TMP` (nothing is compiled)
and checks what the image's runtime stage would receive: the three
binaries CMake built (byte-identical) and the health-check script, all
0755; the tiny package readable by any uid, with the embedded default's
fingerprint (the image serves it with no $TMPDIR); a runtime package list
that apt knows, without -dev packages, with OpenBLAS. As root it then runs
the staged server as uid 10001 with the Dockerfile's ENTRYPOINT + CMD and an
unwritable $TMPDIR, and waits for SERVING through the staged health check.
The Dockerfile's COPY lines must take exactly what build.sh writes.
"""
import filecmp
import json
import os
import re
import shutil
import socket
import stat
import subprocess
import tempfile
import time

import pytest

from gcvla_testing.fixtures import REPO
BUILD_SH = os.path.join(REPO, "deploy", "docker", "build.sh")
DOCKERFILE = os.path.join(REPO, "deploy", "docker", "Dockerfile")
IMAGE_UID = 10001


def fail(message):
    pytest.fail(f"test_image_stage: {message}", pytrace=False)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def embedded_fingerprint(server, tmp):
    """The fingerprint gcvla_server logs for its embedded default model."""
    log_path = os.path.join(tmp, "embedded.log")
    with open(log_path, "wb") as log:
        p = subprocess.Popen([server, "--listen=127.0.0.1:0",
                              "--metrics_address="], stdout=log,
                             stderr=subprocess.STDOUT, start_new_session=True)
        try:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and p.poll() is None:
                with open(log_path, errors="replace") as f:
                    m = re.search(r"fingerprint (sha256:[0-9a-f]+)", f.read())
                if m:
                    return m.group(1)
                time.sleep(0.2)
        finally:
            p.kill()
            p.wait()
    with open(log_path, errors="replace") as f:
        fail(f"the embedded default never logged its fingerprint:\n{f.read()[-2000:]}")


def check_dockerfile_paths():
    """The Dockerfile runs build.sh --out /stage and copies what it writes."""
    with open(DOCKERFILE) as f:
        text = f.read()
    m = re.search(r"build\.sh\b[^\n]*--out (\S+)", text)
    if not m:
        fail("deploy/docker/Dockerfile: no `build.sh ... --out DIR` step")
    stage = m.group(1)
    for needed in (f"COPY --from=builder {stage}/runtime-packages.txt",
                   f"COPY --from=builder {stage}/rootfs/ /"):
        if needed not in text:
            fail(f"deploy/docker/Dockerfile: `{needed}` missing: the runtime "
                 f"stage would not get what build.sh stages in {stage}")


def check_files(out, binaries):
    rootfs = os.path.join(out, "rootfs")
    bin_dir = os.path.join(rootfs, "usr", "local", "bin")
    built = {"gcvla_server": binaries["server"],
             "gcvla_client": binaries["client"],
             "gcvla-model": binaries["model_tool"]}
    for name, source in built.items():
        staged = os.path.join(bin_dir, name)
        if not os.path.isfile(staged) or not filecmp.cmp(staged, source, shallow=False):
            fail(f"{staged}: not the binary CMake built ({source})")
    health = os.path.join(bin_dir, "gcvla-healthcheck")
    if not filecmp.cmp(health, os.path.join(REPO, "deploy", "docker", "healthcheck.sh"),
                       shallow=False):
        fail(f"{health}: not deploy/docker/healthcheck.sh")
    for name in list(built) + ["gcvla-healthcheck"]:
        mode = stat.S_IMODE(os.stat(os.path.join(bin_dir, name)).st_mode)
        if mode != 0o755:
            fail(f"{bin_dir}/{name}: mode {mode:04o}, expected 0755")
    package = os.path.join(rootfs, "opt", "gcvla", "models", "tiny")
    for dirpath, dirnames, filenames in os.walk(os.path.join(rootfs, "opt")):
        for d in dirnames:
            if not os.stat(os.path.join(dirpath, d)).st_mode & stat.S_IXOTH:
                fail(f"{dirpath}/{d}: uid {IMAGE_UID} cannot enter it")
        for f in filenames:
            if not os.stat(os.path.join(dirpath, f)).st_mode & stat.S_IROTH:
                fail(f"{dirpath}/{f}: uid {IMAGE_UID} cannot read it")
    names = sorted(os.listdir(package))
    if names != ["config.json", "manifest.json", "model.safetensors"]:
        fail(f"{package}: holds {names}")
    inspect = subprocess.run([binaries["model_tool"], "inspect", package], capture_output=True,
                             text=True, timeout=120).stdout
    m = re.search(r"fingerprint\s+(sha256:[0-9a-f]+)", inspect)
    return package, m.group(1) if m else None


def check_packages(out):
    path = os.path.join(out, "runtime-packages.txt")
    with open(path) as f:
        packages = f.read().split()
    if packages != sorted(set(packages)) or not packages:
        fail(f"{path}: not a sorted list of unique names: {packages}")
    problems = []
    for p in packages:
        if p.endswith("-dev"):
            problems.append(f"{p}: a -dev package in the runtime image")
        if subprocess.run(["apt-cache", "show", p], capture_output=True).returncode != 0:
            problems.append(f"{p}: apt-cache show finds no such package")
    for prefix in ("libtorch", "libgrpc++", "libopenblas0-pthread", "libc6"):
        if not any(p.startswith(prefix) for p in packages):
            problems.append(f"no {prefix}* package: the binaries link it")
    if problems:
        fail(f"{path}:\n  " + "\n  ".join(problems))
    return packages


def entrypoint_argv():
    with open(DOCKERFILE) as f:
        text = f.read()
    entry = json.loads(re.findall(r"^ENTRYPOINT (.*)$", text, re.M)[-1])
    cmd = json.loads(re.findall(r"^CMD (.*)$", text, re.M)[-1])
    return entry + cmd


def run_as_image_user(out, tmp):
    """As uid 10001 with an unwritable $TMPDIR: the image's command serves."""
    rootfs = os.path.join(out, "rootfs")
    grpc_port, metrics_port = free_port(), free_port()
    argv = []
    for a in entrypoint_argv():
        if a.startswith("/usr/local/bin/"):
            a = rootfs + a
        elif a.startswith("--listen="):
            a = f"--listen=127.0.0.1:{grpc_port}"
        elif a.startswith("--metrics_address="):
            a = f"--metrics_address=127.0.0.1:{metrics_port}"
        elif a.startswith("--model_dir=/"):
            a = "--model_dir=" + rootfs + a[len("--model_dir="):]
        argv.append(a)
    drop = ["setpriv", f"--reuid={IMAGE_UID}", f"--regid={IMAGE_UID}", "--clear-groups"]
    env = dict(os.environ, TMPDIR="/nonexistent/tmp", HOME="/nonexistent")
    log_path = os.path.join(tmp, "image-user.log")
    with open(log_path, "wb") as log:
        p = subprocess.Popen(drop + argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                             start_new_session=True)
        try:
            deadline, rc = time.monotonic() + 120, 1
            while time.monotonic() < deadline and p.poll() is None:
                rc = subprocess.run(drop + [os.path.join(rootfs, "usr/local/bin/gcvla-healthcheck"),
                                            f"127.0.0.1:{grpc_port}"],
                                    capture_output=True, env=env, timeout=30).returncode
                if rc == 0:
                    break
                time.sleep(0.5)
        finally:
            p.kill()
            p.wait()
    if rc != 0:
        with open(log_path, errors="replace") as f:
            fail(f"the staged server as uid {IMAGE_UID} (TMPDIR unwritable) never passed "
                 f"the staged health check; argv {argv}:\n{f.read()[-2000:]}")
    print(f"test_image_stage: as uid {IMAGE_UID} with TMPDIR unwritable, "
          f"{' '.join(entrypoint_argv())} served and gcvla-healthcheck passed")


@pytest.fixture(scope="module")
def binaries(server_binary, client_binary, model_binary):
    return {"server": server_binary, "client": client_binary,
            "model_tool": model_binary}


@pytest.fixture(scope="module")
def staged(build_dir):
    """build.sh --no-build's output: (its --out directory, a scratch
    directory uid 10001 can reach: under /tmp itself, not pytest's 0700
    base)."""
    tmp = tempfile.mkdtemp(prefix="gcvla-stage-")
    os.chmod(tmp, 0o755)  # uid 10001 reaches the staged files below
    out = os.path.join(tmp, "stage")
    started = time.monotonic()
    r = subprocess.run(["bash", BUILD_SH, "--no-build", "--build-dir",
                        build_dir, "--out", out], capture_output=True,
                       text=True, timeout=300)
    try:
        if r.returncode != 0:
            fail(f"build.sh --no-build exited {r.returncode}:\n"
                 f"{r.stdout}{r.stderr}")
        print(f"test_image_stage: {r.stdout.strip()} "
              f"({time.monotonic() - started:.1f} s)")
        yield out, tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def test_the_dockerfile_copies_what_build_sh_stages():
    check_dockerfile_paths()


def test_the_image_gets_the_built_binaries_and_the_embedded_default(
        staged, binaries):
    out, tmp = staged
    package, fingerprint = check_files(out, binaries)
    embedded = embedded_fingerprint(binaries["server"], tmp)
    if fingerprint != embedded:
        fail(f"{package}: fingerprint {fingerprint}, the embedded default's is "
             f"{embedded}: the image would serve another model than "
             f"`gcvla_server` with no --model_dir")
    print(f"test_image_stage: package fingerprint {fingerprint} = embedded default")


def test_the_runtime_packages_are_known_to_apt(staged):
    packages = check_packages(staged[0])
    print(f"test_image_stage: {len(packages)} runtime packages: {' '.join(packages)}")


def test_the_image_user_serves_with_an_unwritable_tmpdir(staged):
    if os.geteuid() != 0 or not shutil.which("setpriv"):
        pytest.skip(f"not root (or no setpriv): the run as uid {IMAGE_UID} "
                    "needs both")
    run_as_image_user(*staged)
