"""`doppler diff` exits like diff(1): 0 equal, 1 different, 2 trouble."""

from __future__ import annotations


def test_exit_codes(run_cli, tmp_path):
    a, b, c = tmp_path / "a.txt", tmp_path / "b.txt", tmp_path / "c.txt"
    a.write_text("# one header\n~p0 U p1\nF p2\n")
    b.write_text("# another header\n\n~p0 U p1   # same formula\nF p2\n")
    c.write_text("~p0 U p1\nF p3\n")
    same = run_cli("diff", a, b)
    assert same.code == 0 and same.out.strip().endswith("equal")
    other = run_cli("diff", a, c)
    assert other.code == 1 and other.out.strip().endswith("different")
    assert run_cli("diff", "-q", a, c).out == ""
    missing = run_cli("diff", a, tmp_path / "nope.txt")
    assert missing.code == 2 and missing.err.startswith("doppler: error:")
