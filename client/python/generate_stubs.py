#!/usr/bin/python3
"""Regenerates gcvla_client/_proto/policy_pb2{,_grpc}.py from
proto/gcvla/v1/policy.proto, or checks (--check) that the checked-in ones
are what the proto gives today.

    /usr/bin/python3 client/python/generate_stubs.py           # rewrite
    /usr/bin/python3 client/python/generate_stubs.py --check   # CI (ctest
                                                    # python_stubs_match_proto)

Uses the system protoc (protobuf-compiler) with gRPC's Python plugin
(protobuf-compiler-grpc), not `python3 -m grpc_tools.protoc`: Debian's
python3-grpc-tools bundles protoc 3.5.1, which refuses proto3 `optional`
(ActOptions.seed). The output is protoc's, with two lines made
package-relative so the stubs import as gcvla_client._proto.* both
installed and from the source tree (protoc writes absolute `gcvla.v1`
names). Deterministic: the same protoc and plugin give the same bytes.
"""

import argparse
import difflib
import os
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
PROTO_DIR = os.path.join(REPO, "proto")
PROTO = "gcvla/v1/policy.proto"
STUBS_DIR = os.path.join(HERE, "gcvla_client", "_proto")

# One line, so protoc's `# -*- coding` line stays within the first two.
HEADER = ("# Checked in: regenerate with client/python/generate_stubs.py "
          "(imports made package-relative).\n")

# (file, protoc's text, the package-relative text). Each must occur exactly
# once, so a protoc that writes something else fails here, not at import.
REWRITES = (
    ("policy_pb2.py", "'gcvla.v1.policy_pb2'", "__name__"),
    ("policy_pb2_grpc.py",
     "from gcvla.v1 import policy_pb2 as gcvla_dot_v1_dot_policy__pb2",
     "from . import policy_pb2 as gcvla_dot_v1_dot_policy__pb2"),
)


def _tool(path, package):
    found = shutil.which(path)
    if not found:
        sys.exit(f"generate_stubs: {path!r} not found; it comes with "
                 f"Debian's {package} (deploy/install-deps.sh)")
    return found


def _protoc_version(protoc):
    return subprocess.run([protoc, "--version"], capture_output=True,
                          text=True).stdout.strip()


def generate(protoc, plugin, proto_dir):
    """-> {file name: text} for the two stubs, rewritten."""
    with tempfile.TemporaryDirectory(prefix="gcvla_stubs_") as out:
        subprocess.run([protoc, f"-I{proto_dir}",
                        f"--plugin=protoc-gen-grpc_python={plugin}",
                        f"--python_out={out}", f"--grpc_python_out={out}",
                        os.path.join(proto_dir, PROTO)], check=True)
        texts = {}
        for name, old, new in REWRITES:
            with open(os.path.join(out, "gcvla", "v1", name),
                      encoding="utf-8") as f:
                text = f.read()
            if text.count(old) != 1:
                sys.exit(f"generate_stubs: expected {old!r} once in protoc's "
                         f"{name} ({_protoc_version(protoc)}), found it "
                         f"{text.count(old)} times")
            texts[name] = HEADER + text.replace(old, new)
        return texts


def _short_diff(old, new, name, max_lines=40, max_width=160):
    lines = list(difflib.unified_diff(
        old.splitlines(), new.splitlines(), f"checked-in {name}",
        f"generated {name}", lineterm=""))
    shown = [line if len(line) <= max_width else line[:max_width] + " ..."
             for line in lines[:max_lines]]
    if len(lines) > max_lines:
        shown.append(f"... {len(lines) - max_lines} more diff lines")
    return "\n".join(shown)


def check(texts, protoc, proto_dir):
    stale = []
    for name, text in texts.items():
        path = os.path.join(STUBS_DIR, name)
        try:
            with open(path, encoding="utf-8") as f:
                current = f.read()
        except FileNotFoundError:
            current = ""
        if current != text:
            stale.append((name, _short_diff(current, text, name)))
    if not stale:
        print(f"generate_stubs: {', '.join(texts)} match "
              f"{os.path.join(proto_dir, PROTO)} ({_protoc_version(protoc)})")
        return 0
    for name, diff in stale:
        print(diff, file=sys.stderr)
    print(f"\ngenerate_stubs: STALE: {', '.join(n for n, _ in stale)} in "
          f"{STUBS_DIR} is not what {_protoc_version(protoc)} generates from "
          f"{os.path.join(proto_dir, PROTO)}. Regenerate with\n"
          f"  /usr/bin/python3 client/python/generate_stubs.py\n"
          f"and commit the result with the proto change.", file=sys.stderr)
    return 1


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true",
                   help="compare with the checked-in stubs; write nothing")
    p.add_argument("--protoc", default="protoc")
    p.add_argument("--grpc_python_plugin", default="grpc_python_plugin")
    p.add_argument("--proto_dir", default=PROTO_DIR,
                   help="the -I root holding gcvla/v1/policy.proto")
    args = p.parse_args(argv)
    protoc = _tool(args.protoc, "protobuf-compiler")
    plugin = _tool(args.grpc_python_plugin, "protobuf-compiler-grpc")
    texts = generate(protoc, plugin, args.proto_dir)
    if args.check:
        return check(texts, protoc, args.proto_dir)
    for name, text in texts.items():
        with open(os.path.join(STUBS_DIR, name), "w", encoding="utf-8") as f:
            f.write(text)
    print(f"generate_stubs: wrote {', '.join(texts)} in {STUBS_DIR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
