"""The README's Python blocks run as written (on Warp CPU: ``device="cuda"`` read as ``"cpu"``, the
16,384 random poses of the first block as 64), in order, in one namespace, in a scratch folder."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"
ON_CPU = {'device="cuda"': 'device="cpu"', "random_pose(16384)": "random_pose(64)"}


def test_readme_python_blocks_run(tmp_path, monkeypatch):
    blocks = re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)
    assert len(blocks) >= 2, "the README's Python API section lost its examples"
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    for i, code in enumerate(blocks):
        for a, b in ON_CPU.items():
            code = code.replace(a, b)
        assert 'device="cuda"' not in code
        exec(compile(code, f"README.md python block {i}", "exec"), ns)
    res, grasps = ns["res"], ns["grasps"]
    assert len(grasps) == 2 and len(res.success) == 2 and res.displacement.shape == (2, 6)
    assert (tmp_path / "grasps.usda").is_file() and (tmp_path / "grasps.npz").is_file()
