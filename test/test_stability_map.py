"""doc/stability_map.py (make stability-map) runs the lockstep cases and draws the figure."""

from pathlib import Path
import re
import runpy

ROOT = Path(__file__).resolve().parents[1]


def test_stability_map_draws_the_measured_runs_on_their_model(tmp_path, capfd):
    """The script writes the PNG, and each run's dots lie on its model line to rounding."""
    script = runpy.run_path(str(ROOT / 'doc' / 'stability_map.py'))
    out = tmp_path / 'map.png'
    script['main'](['--out', str(out), '--duration', '0.05', '--products', '0.9'])
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    deviations = re.findall(r'largest \|measured - model\| (\S+) rad', capfd.readouterr().out)
    assert len(deviations) == len(script['CASES'])
    assert max(float(d) for d in deviations) < 1e-12
