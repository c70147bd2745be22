"""The README's Quick start is the contract: its test command is the one CI runs."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    cmd = re.search(r'^TEST_COMMAND="(.*)"$', ci, re.M).group(1)
    readme = (ROOT / "README.md").read_text()
    quick = readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```(?:sh|bash)?\n(.*?)```", quick, re.S)
    commands = [line for b in blocks for line in b.strip().splitlines() if line and not line.startswith("#")]
    assert len(commands) == 2, commands
    assert commands[1] == cmd


def _yaml_after(heading: str) -> str:
    readme = (ROOT / "README.md").read_text()
    return re.search(r"```yaml\n(.*?)```", readme.split(heading, 1)[1], re.S).group(1)


def test_readme_examples_load(tmp_path):
    # The README's configuration and mission examples are what users copy: they must load as written.
    from clover_stsmc.config import load_config
    from clover_stsmc.node.mission import load_mission

    (tmp_path / "c.yaml").write_text(_yaml_after("## Configuration"))
    (tmp_path / "m.yaml").write_text(_yaml_after("### Missions and the map frame"))
    cfg = load_config(tmp_path / "c.yaml")
    assert cfg.node.component_id == 191 and cfg.control.limits.tilt_max_deg == 45
    assert load_mission(tmp_path / "m.yaml").trajectory == "helix"
