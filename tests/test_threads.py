"""core.threads: a job's thread count comes from its option, else from the batch's share of the cores."""

from __future__ import annotations

from core.threads import THREADS_ENV, cpu_threads, share_environment


def test_an_option_count_wins_over_the_share(monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "3")
    assert cpu_threads(5) == 5
    assert cpu_threads(-1) == 3
    assert cpu_threads(0) == 3


def test_no_share_leaves_the_library_default(monkeypatch):
    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert cpu_threads(-1) == -1
    assert cpu_threads(0) == 0
    monkeypatch.setenv(THREADS_ENV, "many")  # not a count: ignored rather than guessed at
    assert cpu_threads(-1) == -1


def test_share_of_the_cores(monkeypatch):
    monkeypatch.delenv(THREADS_ENV, raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert share_environment(1, cores=2) == {}
    assert share_environment(2, cores=2) == {THREADS_ENV: "1", "OMP_NUM_THREADS": "1"}
    assert share_environment(3, cores=16) == {THREADS_ENV: "5", "OMP_NUM_THREADS": "5"}
    assert share_environment(4, cores=2) == {THREADS_ENV: "1", "OMP_NUM_THREADS": "1"}
    monkeypatch.setenv("OMP_NUM_THREADS", "2")  # the user's own setting stays
    assert share_environment(2, cores=2) == {THREADS_ENV: "1"}

