"""deploy/nginx/gcvla-grpc.conf made fit for a test: the replicas, a
loopback port and a scratch directory substituted in. Used by
gcvla_testing/processes.py, and as a script by the C++ failover test:

    /usr/bin/python3 tests/testing/nginx_test_config.py PORT DIR \\
        127.0.0.1:5001 127.0.0.1:5002 ... > DIR/nginx.conf
"""

import os
import re
import sys

NGINX_CONF = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..",
                          "..", "deploy", "nginx", "gcvla-grpc.conf")


def nginx_config(upstreams, port, directory, source=NGINX_CONF):
    """deploy/nginx/gcvla-grpc.conf for a test: its upstream servers
    replaced by `upstreams` (host:port, keeping the first line's
    parameters), its listen address by 127.0.0.1:port, its absolute paths
    (pid, logs) moved into `directory`, and temp paths there too."""
    with open(source) as f:
        text = f.read()
    block = re.search(r"upstream\s+gcvla_replicas\s*\{.*?\n\s*\}", text,
                      re.S)
    assert block, f"{source}: no `upstream gcvla_replicas {{ ... }}` block"
    lines = re.findall(r"^([ \t]*)server\s+(\S+)([^;]*);", block.group(0),
                       re.M)
    assert lines, f"{source}: the upstream block has no server line"
    indent, _, params = lines[0]
    servers = "\n".join(f"{indent}server {u}{params};" for u in upstreams)
    body = re.sub(r"^[ \t]*server\s+\S+[^;]*;\n", "", block.group(0),
                  flags=re.M)
    body = body.replace("{\n", "{\n" + servers + "\n", 1)
    text = text.replace(block.group(0), body)
    text, listens = re.subn(r"^(\s*listen\s+)\S+", rf"\g<1>127.0.0.1:{port}",
                            text, flags=re.M)
    assert listens == 1, f"{source}: {listens} listen lines, expected 1"
    for prefix in ("/var/log/nginx/", "/run/", "/var/run/"):
        text = text.replace(prefix, directory + "/")
    temp = "".join(f"    {name}_temp_path {directory}/{name}_temp;\n"
                   for name in ("client_body", "proxy", "fastcgi", "uwsgi",
                                "scgi"))
    text, n = re.subn(r"^http\s*\{\n", lambda m: m.group(0) + temp, text,
                      count=1, flags=re.M)
    assert n == 1, f"{source}: no `http {{` line"
    return text


if __name__ == "__main__":
    if len(sys.argv) < 4:
        sys.exit(f"usage: {sys.argv[0]} PORT DIR UPSTREAM...")
    sys.stdout.write(nginx_config(sys.argv[3:], int(sys.argv[1]),
                                  sys.argv[2]))
