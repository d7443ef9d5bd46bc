"""Gymnasium actions of both action modes: every action is executed or refused with the env's
`InvalidActionError` and a one-line message; never another exception, never a silent conversion."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from envs.env import ClosedLoopEnv
from envs.trajectory import PLAN_STEPS, InvalidActionError

SCENARIO = "merge"  # quick to step and to reset
SHAPES = {"trajectory": (PLAN_STEPS, 2), "control": (2,)}
MESSAGE_STARTS = {"trajectory": ("planned trajectory", "planned waypoint"), "control": ("control action",)}
MAX_MESSAGE_CHARS = 300  # one readable line
FUZZ_EXAMPLES = 300  # per action mode: a few seconds each
FUZZ_SETTINGS = settings(max_examples=FUZZ_EXAMPLES, deadline=None, derandomize=True, database=None,
                         suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


class ActionRunner:
    """One env per action mode, reused across examples; re-reset when an episode ends."""

    def __init__(self, mode: str):
        self.mode = mode
        self.env = ClosedLoopEnv(SCENARIO, action_mode=mode)
        self.env.reset(seed=0)
        self.executed = self.refused = 0

    def step(self, action):
        """Steps the env; returns the `InvalidActionError` message when the action is refused."""
        try:
            _, _, terminated, truncated, _ = self.env.step(action)
        except InvalidActionError as err:
            self.refused += 1
            return str(err)
        self.executed += 1
        if terminated or truncated:
            self.env.reset(seed=0)
        return None


@pytest.fixture(scope="module", params=sorted(SHAPES))
def runner(request):
    runner = ActionRunner(request.param)
    yield runner
    runner.env.close()


def _assert_clear(message: str, mode: str) -> None:
    assert message.startswith(MESSAGE_STARTS[mode]) and "\n" not in message and len(message) < MAX_MESSAGE_CHARS, message


def _valid(mode: str) -> np.ndarray:
    return np.zeros(SHAPES[mode]) if mode == "control" else np.stack([np.arange(1, 7) * 5.0, np.zeros(6)], axis=1)


def _bad_actions(mode: str) -> dict:
    good = _valid(mode)
    return {
        "string dtype": good.astype(str),
        "complex dtype": good + 1j,
        "complex dtype, zero imaginary part": good.astype(complex),
        "object array": good.astype(object),
        "bool array": np.zeros(SHAPES[mode], dtype=bool),  # False would pass as 0.0
        "nested list of wrong shape": [[1.0, 2.0], [3.0]] * 3,
        "None": None,
        "a string": "forward",
        "a dict": {"x": 1.0},
        "list with None": [None] * SHAPES[mode][0],
    }


@pytest.mark.parametrize("case", sorted(_bad_actions("control")))
def test_actions_that_are_not_real_numbers_raise_invalid_action(runner, case):
    message = runner.step(_bad_actions(runner.mode)[case])
    assert message is not None, f"{case} was executed"
    _assert_clear(message, runner.mode)


def test_valid_actions_still_run(runner):
    runner.env.reset(seed=0)
    assert runner.step(_valid(runner.mode)) is None
    assert runner.env.unwrapped.episode_log().time_s[-1] == pytest.approx(0.5)  # one planning period driven


INSIDE_BOTH_SPACES = 0.6  # |value| this small is a valid plan coordinate (m) and control (m/s^2, rad)
_finite = st.floats(-200.0, 200.0)
_any_float = st.floats(allow_nan=True, allow_infinity=True)
_scalar = st.one_of(_finite, _any_float, st.integers(-10**30, 10**30), st.booleans(), st.none(), st.text(max_size=5),
                    st.complex_numbers(max_magnitude=100.0))


def _actions(mode: str):
    shape = SHAPES[mode]
    inside = hnp.arrays(np.float64, shape, elements=st.floats(-INSIDE_BOTH_SPACES, INSIDE_BOTH_SPACES))  # executed
    near = hnp.arrays(np.float64, shape, elements=_finite)  # some out of range
    any_dtype = hnp.arrays(st.one_of(hnp.integer_dtypes(), hnp.unsigned_integer_dtypes(), hnp.floating_dtypes(),
                                     hnp.complex_number_dtypes(), hnp.boolean_dtypes(), hnp.unicode_string_dtypes(),
                                     hnp.byte_string_dtypes(), hnp.datetime64_dtypes()),
                           st.one_of(st.just(shape), hnp.array_shapes(min_dims=0, max_dims=3, max_side=7)))
    nested = st.recursive(_scalar, lambda inner: st.lists(inner, max_size=7), max_leaves=20)
    objects = hnp.arrays(object, shape, elements=_scalar)
    return st.one_of(inside, inside, near, any_dtype, nested, objects, _scalar)


def _is_real_of_shape(action, shape) -> bool:
    try:
        array = np.asarray(action)
    except ValueError:  # ragged
        return False
    return array.dtype.kind in "iuf" and array.shape == shape


def test_fuzzed_actions_are_executed_or_refused_clearly(runner):
    mode = runner.mode
    runner.env.reset(seed=0)
    runner.executed = runner.refused = 0

    @FUZZ_SETTINGS
    @given(action=_actions(mode))
    def check(action):
        message = runner.step(action)
        if message is None:  # executed: it was real numbers of the right shape, not a silent conversion
            assert _is_real_of_shape(action, SHAPES[mode]), repr(action)
        else:
            _assert_clear(message, mode)

    check()
    print(f"{mode}: {runner.executed} executed, {runner.refused} refused of {FUZZ_EXAMPLES} examples")
    assert runner.executed > 0 and runner.refused > 0  # both outcomes were exercised
