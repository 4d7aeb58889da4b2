# Sourced by the bench scripts that write docs/measured/ files: what each
# file records about its run. Needs ROOT (the checkout) set.

# A TCP port free on 127.0.0.1 now (for a server started next).
free_port() {
  /usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()'
}

# The run's JSON header: machine, date, load average, commit. Take it just
# before the measurement it describes.
run_header() {
  echo "{\"machine\": \"$(nproc) vCPU $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)\"," \
    "\"date\": \"$(date -u +%Y-%m-%dT%H:%M:%SZ)\"," \
    "\"load_average\": \"$(cut -d' ' -f1-3 /proc/loadavg)\"," \
    "\"commit\": \"$(git -C "$ROOT" rev-parse --short HEAD)\"}"
}

# stamp_run IN OUT HEADER [COMMAND]: writes IN's JSON to OUT with HEADER as
# its "run" (and COMMAND, when given, as run.command).
stamp_run() {
  /usr/bin/python3 - "$@" <<'PY'
import json, sys
data = json.load(open(sys.argv[1]))
data["run"] = json.loads(sys.argv[3])
if len(sys.argv) > 4:
    data["run"]["command"] = sys.argv[4]
json.dump(data, open(sys.argv[2], "w"), indent=1, sort_keys=True)
PY
}
