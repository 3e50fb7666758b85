from __future__ import annotations

from stackrl.cli import main
from tests.train.helpers import fast_agent


def test_plot_single_run_writes_its_pngs(tmp_path, capsys):
    agent = fast_agent("fstd3-cg", seed=0)
    agent.attach(tmp_path / "run")
    agent.learn(2000)
    assert main(["plot", str(tmp_path / "run")]) == 0
    printed = capsys.readouterr().out.split()
    names = sorted(p.name for p in (tmp_path / "run" / "plots").iterdir())
    assert names == ["diagnostics.png", "eval_return.png", "losses.png"]
    assert len(printed) == 3
    assert all((tmp_path / "run" / "plots" / n).stat().st_size > 5000 for n in names)
    assert main(["plot", str(tmp_path / "nothing")]) == 2
