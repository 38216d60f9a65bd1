"""tools/profile_suite.py: py-spy's samples of a suite run summed by owner, hot spot and import (issue 22)."""

import pytest
from conftest import require_tool, tool

profile = tool("profile_suite")

WORKER = 'process 100:"python -m pytest -n 2";process 101:"/venv/bin/python -u -c import sys;exec(eval(sys.stdin.readline()))"'
RAW = "\n".join([
    # a test of tests/test_logs.py in an xdist worker: the logs fit's compiled chain, twice at two lines
    f"{WORKER};test_fit (test_logs.py:40);identify (tapeid/ident/_identify.py:10);"
    "LogsProblem.simulate (tapeid/ident/_logs_problem.py:280);SensitivityStep.run (tapeid/ident/_logs_chain.py:108) 30",
    f"{WORKER};test_fit (test_logs.py:40);identify (tapeid/ident/_identify.py:10);"
    "LogsProblem.simulate (tapeid/ident/_logs_problem.py:280);SensitivityStep.run (tapeid/ident/_logs_chain.py:110) 10",
    # a command a test runs: tapeid tune, in IPOPT
    'process 100:"python -m pytest -n 2";process 200:"/venv/bin/python3 /venv/bin/tapeid tune design/tune.toml";'
    "main (tapeid/cli.py:150);TuningNLP.solve (tapeid/tune/_nlp.py:315);IpoptSolver.__call__ (tapeid/model/_ipopt.py:115) 20",
    # a notebook kernel importing scipy through tapeid
    'process 300:"/venv/bin/python -m ipykernel_launcher -f /tmp/k.json";<module> (1234.py:1);'
    "_find_and_load (<frozen importlib._bootstrap>:1176);<module> (tapeid/model/__init__.py:1);"
    "_find_and_load (<frozen importlib._bootstrap>:1176);<module> (scipy/linalg/__init__.py:1) 8",
    # a pool worker of the report's batch, outside tapeid's frames at the leaf
    'process 400:"python -B -c from multiprocessing.spawn import spawn_main; spawn_main(tracker_fd=5)";'
    "_pool_item (tapeid/report/_batch.py:240);savefig (matplotlib/figure.py:3300) 12",
    # a command line with a newline in it, cut in two by py-spy's format: skipped
    'process 500:"bash -c cat <<EOF',
])


def test_samples_are_summed_by_owner_hot_spot_and_import():
    s = profile.summarise(profile.parse_raw(RAW.splitlines()), rate_hz=10.0)
    assert s.total_s == pytest.approx(8.0)  # 80 samples at 10 Hz
    owners = dict(s.by_owner)
    assert owners == {"test_logs.py": 4.0, "command: tapeid tune": 2.0, "notebook kernel": 0.8,
                      "worker process: _pool_item (tapeid/report/_batch.py)": 1.2}
    spots = dict(s.by_spot)
    # the two lines of one function are one place; an import is counted apart, not as a hot spot
    assert spots["SensitivityStep.run (tapeid/ident/_logs_chain.py) < "
                 "LogsProblem.simulate (tapeid/ident/_logs_problem.py)"] == pytest.approx(4.0)
    assert spots["IpoptSolver.__call__ (tapeid/model/_ipopt.py) < TuningNLP.solve (tapeid/tune/_nlp.py)"] == 2.0
    assert spots["_pool_item (tapeid/report/_batch.py)"] == pytest.approx(1.2)
    assert s.import_s == pytest.approx(0.8) and dict(s.by_import) == {"scipy": pytest.approx(0.8)}
    assert sum(spots.values()) + s.import_s == pytest.approx(s.total_s)
    text = profile.report(s, top=2)
    assert "imports 0.8 s (10.0 %)" in text
    assert "     4.0  50.0%  test_logs.py" in text
    assert "(2 more)" in text  # four owners, two shown


def test_the_command_reads_a_recorded_run_and_refuses_what_it_cannot_read(tmp_path, capsys):
    raw = tmp_path / "prof.txt"
    raw.write_text(RAW + "\n")
    assert profile.main(["--raw", str(raw), "--rate", "10"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("samples: 8.0 s of busy thread time at 10 Hz")
    with pytest.raises(SystemExit, match="nope.txt: no such file"):
        profile.main(["--raw", str(tmp_path / "nope.txt")])
    with pytest.raises(ValueError, match="rate_hz: expected a positive sampling rate, got 0"):
        profile.summarise([], 0.0)


def test_the_compiler_wrapper_logs_each_compile_and_the_log_is_summed_by_library(tmp_path):
    """gcc is no Python process, so py-spy does not sample it: the run's $CC is a wrapper that runs the
    compiler and logs each output file with its CPU seconds; the table sums them by library kind."""
    import subprocess

    cc = require_tool(("cc", "gcc", "clang"), "a C compiler", "apt-get install gcc")
    log = tmp_path / "cc.log"
    wrapper = profile.compiler_wrapper(tmp_path, log, cc)
    lib = tmp_path / "tapeid_logs_step_0799e44ccd-64eefab705620922e5e5.123.tmp"
    src = "double f(double x) { return 2 * x; }\n"
    done = subprocess.run([str(wrapper), "-O1", "-shared", "-fPIC", "-o", str(lib), "-x", "c", "-"], input=src,
                          text=True, capture_output=True)
    assert done.returncode == 0, done.stderr
    assert lib.is_file()
    name, seconds = log.read_text().split()
    assert name == lib.name and float(seconds) >= 0.0
    bad = subprocess.run([str(wrapper), "-o", str(tmp_path / "x.so"), "-x", "c", "-"], input="not C\n", text=True,
                         capture_output=True)
    assert bad.returncode != 0  # the compiler's status is the wrapper's
    rows = profile.compiles(["tapeid_logs_step_0799e44ccd-64eefab705620922e5e5.123.tmp 9.5",
                             "tapeid_logs_step_b4520d1cc2-2fd195ec25055df45db6.77.tmp 10.5",
                             "tapeid_lab_sample-82e8a90460e0ed897f7c.19340.tmp 1.25", "a torn line"])
    assert rows == (("tapeid_logs_step", 2, 20.0), ("tapeid_lab_sample", 1, 1.25))
    text = profile.compile_report(rows)
    assert "3 compiles, 21.2 s of CPU" in text and "    20.0      2  tapeid_logs_step" in text
