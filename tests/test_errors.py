"""The `error:` line of the entry points: one line, and the traceback behind it only where the
user asks for it (SOC_JAX_TRACEBACK=1), a cause hidden by `raise ... from None` included."""

import pytest

from soc_jax import errors, train


def _hidden_cause() -> ValueError:
    try:
        try:
            raise OSError(28, "No space left on device")
        except OSError:
            raise ValueError("writing metrics.jsonl failed") from None
    except ValueError as err:
        return err


def test_the_traceback_and_its_hidden_cause_show_only_when_asked(monkeypatch, capsys):
    monkeypatch.delenv(errors.TRACEBACK_VAR, raising=False)
    err = _hidden_cause()
    errors.report("writing metrics.jsonl failed (No space left on device)", err)
    assert (
        capsys.readouterr().err == "error: writing metrics.jsonl failed (No space left on device)\n"
    )
    monkeypatch.setenv(errors.TRACEBACK_VAR, "1")
    errors.report("writing metrics.jsonl failed (No space left on device)", err)
    shown = capsys.readouterr().err
    assert shown.count("Traceback (most recent call last)") == 2
    cause = shown.index("OSError: [Errno 28] No space left on device")
    assert cause < shown.index("ValueError: writing metrics.jsonl failed")
    assert shown.endswith("\nerror: writing metrics.jsonl failed (No space left on device)\n")


@pytest.mark.parametrize("asked", [False, True])
def test_train_s_bad_input_line_follows_its_traceback_only_when_asked(asked, monkeypatch, capsys):
    if asked:
        monkeypatch.setenv(errors.TRACEBACK_VAR, "1")
    else:
        monkeypatch.delenv(errors.TRACEBACK_VAR, raising=False)
    assert train.main(["num_optoins=3"]) == train.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    line = "error: unknown key 'num_optoins'; did you mean 'num_options'?"
    assert err.splitlines()[-1].startswith(line)
    assert ("Traceback (most recent call last)" in err) == asked
    assert (len(err.splitlines()) == 1) != asked
