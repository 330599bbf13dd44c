"""The profiler's parts that do not need a session: py-spy's collapsed stacks, /proc CPU."""
import os

from orchestrator.cli.bench_profile import cpu_s, top_functions


def test_top_functions_inclusive_and_self(tmp_path):
    raw = tmp_path / "p.txt"
    raw.write_text("thread (1);main (/a/node.py:3);tick (/a/node.py:9);render (/b/render.py:5) 30\n"
                   "thread (1);main (/a/node.py:3);tick (/a/node.py:9) 10\n"
                   "thread (1);main (/a/node.py:3);wait (/c/q.py:1) 60\n")
    total, rows = top_functions(raw, 10)
    got = {f: (round(i, 2), round(o, 2)) for f, i, o in rows}
    assert total == 100
    assert got["tick (node.py)"] == (0.4, 0.1)
    assert got["render (render.py)"] == (0.3, 0.3)
    assert got["wait (q.py)"] == (0.6, 0.6)


def test_cpu_of_this_process_grows():
    a = cpu_s(os.getpid())
    sum(i * i for i in range(2_000_000))
    assert cpu_s(os.getpid()) > a
    assert cpu_s(2**22 + 12345) is None
