"""The PackML transition table: every allowed and every refused command, and state complete."""

from __future__ import annotations

import pytest

from rog_cell.cell.packml import (
    ACTING_STATES,
    WAIT_STATES,
    Command,
    CommandRefused,
    State,
    allowed_commands,
    apply_command,
    state_complete,
)

S, C = State, Command

EXPECTED: dict[State, dict[Command, State]] = {
    S.STOPPED: {C.RESET: S.RESETTING, C.ABORT: S.ABORTING},
    S.RESETTING: {C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.IDLE: {C.START: S.STARTING, C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.STARTING: {C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.EXECUTE: {C.HOLD: S.HOLDING, C.SUSPEND: S.SUSPENDING, C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.COMPLETING: {C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.COMPLETE: {C.RESET: S.RESETTING, C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.HOLDING: {C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.HELD: {C.UNHOLD: S.UNHOLDING, C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.UNHOLDING: {C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.SUSPENDING: {C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.SUSPENDED: {
        C.UNSUSPEND: S.UNSUSPENDING,
        C.HOLD: S.HOLDING,
        C.STOP: S.STOPPING,
        C.ABORT: S.ABORTING,
    },
    S.UNSUSPENDING: {C.STOP: S.STOPPING, C.ABORT: S.ABORTING},
    S.STOPPING: {C.ABORT: S.ABORTING},
    S.ABORTING: {},
    S.ABORTED: {C.CLEAR: S.CLEARING},
    S.CLEARING: {C.ABORT: S.ABORTING},
}


def test_table_covers_every_state() -> None:
    assert set(EXPECTED) == set(State)


@pytest.mark.parametrize("state", list(State))
@pytest.mark.parametrize("command", list(Command))
def test_each_command_in_each_state(state: State, command: Command) -> None:
    expected = EXPECTED[state].get(command)
    if expected is None:
        with pytest.raises(CommandRefused) as info:
            apply_command(state, command)
        assert info.value.state is state and info.value.command is command
        assert set(info.value.allowed) == set(EXPECTED[state])
        assert state.value in str(info.value)
    else:
        assert apply_command(state, command) is expected


def test_allowed_commands_lists_exactly_the_accepted_ones() -> None:
    for state in State:
        assert set(allowed_commands(state)) == set(EXPECTED[state])


def test_state_complete_chain_from_stopped_to_execute_and_back() -> None:
    state = apply_command(S.STOPPED, C.RESET)
    state = state_complete(state)
    assert state is S.IDLE
    state = state_complete(apply_command(state, C.START))
    assert state is S.EXECUTE
    state = state_complete(state_complete(state))
    assert state is S.COMPLETE
    assert state_complete(apply_command(S.ABORTED, C.CLEAR)) is S.STOPPED
    assert state_complete(apply_command(S.EXECUTE, C.STOP)) is S.STOPPED
    assert state_complete(apply_command(S.HELD, C.UNHOLD)) is S.EXECUTE
    assert state_complete(apply_command(S.SUSPENDED, C.UNSUSPEND)) is S.EXECUTE


def test_wait_states_only_leave_by_command() -> None:
    assert WAIT_STATES == {S.STOPPED, S.IDLE, S.COMPLETE, S.HELD, S.SUSPENDED, S.ABORTED}
    assert ACTING_STATES.isdisjoint(WAIT_STATES) and S.EXECUTE not in ACTING_STATES
    for state in WAIT_STATES:
        with pytest.raises(ValueError, match="wait state"):
            state_complete(state)


def test_published_names() -> None:
    assert [s.value for s in State][:5] == ["Stopped", "Resetting", "Idle", "Starting", "Execute"]
    assert Command("unsuspend") is C.UNSUSPEND
