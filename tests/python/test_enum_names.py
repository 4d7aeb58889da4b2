"""One name per enum value across the languages: the Python client reads
its option tables from the proto descriptors, the C++ CLI derives the same
names (proto/enum_names.h), and the PyTorch reference takes the same names
for the options the model implements."""

import re
import subprocess

from gcvla_client import types
from gcvla_client._stubs import policy_pb2 as pb
from gcvla_client.request import OPTION_NAMES
from gcvla_ref import inputs as ref_inputs


def test_names_are_proto_value_names_without_prefix():
    assert types.enum_names(pb.GcrfMode.DESCRIPTOR) == {
        "router": pb.GCRF_MODE_ROUTER, "off": pb.GCRF_MODE_OFF,
        "forced_on": pb.GCRF_MODE_FORCED_ON}
    assert types.IMAGE_ENCODINGS == {"rgb8": pb.IMAGE_ENCODING_RGB8,
                                     "jpeg": pb.IMAGE_ENCODING_JPEG,
                                     "png": pb.IMAGE_ENCODING_PNG}
    assert types.VIEW_NAMES == ("head", "wrist_left", "wrist_right")
    assert types.name_of(types.CAMERA_SLOTS, 0) == "unspecified"
    assert types.name_of(types.CAMERA_SLOTS, 9) == "9"


def test_every_enum_field_of_act_options_is_an_option():
    enum_fields = [f.name for f in pb.ActOptions.DESCRIPTOR.fields
                   if f.enum_type is not None]
    assert enum_fields == ["gcrf_mode", "placement", "reader_mode",
                           "diagnostics"]
    for name in enum_fields + ["seed", "priority"]:
        assert name in OPTION_NAMES


def test_reference_takes_the_same_option_names():
    for field, table in (("gcrf_mode", ref_inputs.GCRF_MODES),
                         ("placement", ref_inputs.PLACEMENTS),
                         ("reader_mode", ref_inputs.READER_MODES)):
        assert set(table) == set(types.OPTION_ENUMS[field]), field


def _cli_choices(client_binary, flag):
    """The names gcvla_client lists when it refuses a value of --flag (it
    checks flags before it connects anywhere)."""
    run = subprocess.run([client_binary, f"--{flag}=bogus",
                          "--address=127.0.0.1:1"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 1, run.stderr
    match = re.search(rf'--{flag}: unknown value "bogus"; expected one of '
                      r'([a-z0-9_, ]+)', run.stderr)
    assert match, run.stderr
    return match.group(1).split(", ")


def test_cli_takes_the_same_names_as_the_python_client(client_binary):
    for field in ("gcrf_mode", "placement", "reader_mode", "diagnostics"):
        assert _cli_choices(client_binary, field) == \
            list(types.OPTION_ENUMS[field]), field
    assert _cli_choices(client_binary, "image_encoding") == \
        list(types.IMAGE_ENCODINGS)
