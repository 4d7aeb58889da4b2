"""What the Python suites share: fixtures (fixtures.py, which each suite's
conftest.py imports), the server and nginx subprocesses (processes.py),
fakes, observations, the EpisodeState reader, the parity runners, the
deploy manifests' reader (deploy_manifests.py, k8s_resolve.py) and the
golden rule files (golden.py, tests/golden/).

Not a production package: ctest puts tests/testing on PYTHONPATH beside
client/python, models/python and sim (tests/python/CMakeLists.txt)."""
