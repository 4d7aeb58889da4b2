"""The Python client against the golden rule files it shares with the C++
client (tests/golden/, read by tests/client/retry_policy_test.cc and
channel_target_test.cc too): which failed calls are retried and the pause
before each try (retry_classification.json), and what an address becomes on
the channel and which targets are loopback (address_parsing.json)."""

import grpc
import pytest

from gcvla_client import PolicyClient, RetryPolicy, errors
from gcvla_client.channel import is_loopback_target, parse_address
from gcvla_testing import golden
from gcvla_testing.fakes import FakeRpcError

RETRY = golden.load("retry_classification.json")
ADDRESSES = golden.load("address_parsing.json")


def _ids(cases, key):
    return [f"{i}:{c[key]!r}"[:60] for i, c in enumerate(cases)]


@pytest.mark.parametrize("case", RETRY["statuses"],
                         ids=_ids(RETRY["statuses"], "message"))
def test_each_status_is_classified_as_the_golden_file_says(case):
    error = FakeRpcError(grpc.StatusCode[case["code"]], case["message"])
    assert (errors.is_retryable(error), errors.is_transport_reset(error),
            errors.is_dropped_at_shutdown(error)) == (
        case["retryable"], case["transport_reset"],
        case["dropped_at_shutdown"]), case["why"]


def test_the_default_policy_is_the_golden_one():
    policy = RetryPolicy()
    assert {name: getattr(policy, name) for name in RETRY["policy"]} == \
        RETRY["policy"]


@pytest.mark.parametrize("case", RETRY["backoff"],
                         ids=_ids(RETRY["backoff"], "before_try"))
def test_each_pause_is_the_golden_one(case):
    policy = RetryPolicy(**case["policy"])
    # backoff_s takes the try that failed: the one before before_try.
    pause = policy.backoff_s(case["before_try"] - 1,
                             unit_random=case["unit_random"])
    assert pause == pytest.approx(case["pause_s"], abs=1e-9)


@pytest.mark.parametrize("fields", RETRY["valid_policies"])
def test_valid_policies_are_taken(fields):
    RetryPolicy(**fields)


@pytest.mark.parametrize("case", RETRY["invalid_policies"],
                         ids=_ids(RETRY["invalid_policies"], "field"))
def test_invalid_policies_are_refused_naming_the_field(case):
    with pytest.raises(ValueError) as refused:
        RetryPolicy(**case["policy"])
    assert case["field"] in str(refused.value)


@pytest.mark.parametrize("case", ADDRESSES["parse"],
                         ids=_ids(ADDRESSES["parse"], "address"))
def test_each_address_parses_as_the_golden_file_says(case):
    if "error" in case:
        with pytest.raises(ValueError) as refused:
            parse_address(case["address"])
        assert str(refused.value) == case["error"]
        with pytest.raises(ValueError) as refused:
            PolicyClient(case["address"])
        assert str(refused.value) == case["error"]
        return
    assert parse_address(case["address"]) == (case["target"],
                                              case["balanced"])
    with PolicyClient(case["address"]) as client:  # connects lazily
        assert client.target == case["target"]


@pytest.mark.parametrize("case", ADDRESSES["loopback"],
                         ids=_ids(ADDRESSES["loopback"], "target"))
def test_each_target_is_loopback_as_the_golden_file_says(case):
    assert is_loopback_target(case["target"]) == case["loopback"]
