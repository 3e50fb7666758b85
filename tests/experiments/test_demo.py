"""`make demo`'s job, shortened: both runs, both panels, the printed summary."""

from __future__ import annotations

from stackrl.experiments import demo


def test_demo_trains_td3_and_fstd3_and_draws_one_png(tmp_path, capsys):
    assert demo.main(["--out", str(tmp_path), "--steps", "2000"]) == 0
    out = capsys.readouterr().out
    assert "td3: final evaluation return" in out and "fstd3: median cos" in out
    fractions = [float(ln.rsplit("= ", 1)[1]) for ln in out.splitlines() if "at the bounds =" in ln]
    assert len(fractions) == 2 and all(0.0 <= f <= 1.0 for f in fractions)
    png = tmp_path / "learning_curves.png"
    assert png.exists() and png.stat().st_size > 10_000
    # Rerunning resumes the finished runs instead of refusing or retraining them: their logs
    # are left as they were, byte for byte.
    logs = sorted(tmp_path.glob("*/progress.csv"))
    assert len(logs) == 2
    before = [p.read_bytes() for p in logs]
    assert demo.main(["--out", str(tmp_path), "--steps", "2000"]) == 0
    assert [p.read_bytes() for p in logs] == before
