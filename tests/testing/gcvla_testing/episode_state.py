"""The EpisodeState blob layout (server/episode_state_codec.h), read here
only to compare the server's h_flow and previous chunk with the
reference's."""

import hashlib
import struct

import numpy as np


def episode_state_fields(blob, episode_id=None):
    """-> (fingerprint, step, h_flow, previous_chunk), np.float32 arrays;
    checks magic, version 3 and, given the episode id of an unsigned
    state, its sha256 tag."""
    assert blob[:4] == b"GCES", blob[:4]
    (version, auth, _key_id, n) = struct.unpack_from("<HHIH", blob, 4)
    assert version == 3
    if episode_id is not None and auth == 0:
        bound = struct.pack("<I", len(episode_id)) + episode_id.encode()
        assert hashlib.sha256(bound + blob[:-32]).digest() == blob[-32:]
    fingerprint = blob[14:14 + n].decode()
    step, count = struct.unpack_from("<qI", blob, 14 + n)
    h_flow = np.frombuffer(blob, "<f4", count, 14 + n + 12)
    at = 14 + n + 12 + 4 * count
    (chunk_count,) = struct.unpack_from("<I", blob, at)
    previous_chunk = np.frombuffer(blob, "<f4", chunk_count, at + 4)
    assert at + 4 + 4 * chunk_count + 32 == len(blob)
    return fingerprint, step, h_flow, previous_chunk


def decode_episode_state(blob, episode_id=None):
    """-> (fingerprint, step, h_flow np.float32)."""
    return episode_state_fields(blob, episode_id)[:3]


def episode_state_previous_chunk(blob):
    """The chunk the state's response answered: normalized, H_A x physical
    dims, flattened (np.float32)."""
    return episode_state_fields(blob)[3]
