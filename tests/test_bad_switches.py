"""Bad input that used to slip through, refused before any work (issue 26, point 6): a misspelt
``variant=`` / ``debug=`` option, a non-bool switch, a YAML syntax error in a user's config folder."""

from __future__ import annotations

import pytest
from conftest import compose_cfg
from hydra.errors import MissingConfigException

from sdsnet.cli import check_user_config_files
from sdsnet.run import prepare


@pytest.mark.parametrize(("override", "group", "options"), [
    ("variant=beta-up", "variant", ["beta_up", "s_down", "setpoints_a", "setpoints_b"]),
    ("debug=smok", "debug", ["smoke"]),
])  # fmt: skip
def test_a_misspelt_option_fails_listing_the_options(override, group, options):
    """``variant`` and ``debug`` are not ``optional`` defaults any more: a name that does not exist
    was skipped silently (the plain main job ran and exited 0); now Hydra names it and the options."""
    with pytest.raises(MissingConfigException) as info:
        compose_cfg([override])
    text = str(info.value)
    name = override.split("=", 1)[1]
    assert f"Could not find '{group}/{name}'" in text
    assert all(f"\t{o}\n" in text + "\n" for o in options), text


def test_no_variant_or_debug_composes_the_plain_main_job():
    cfg = compose_cfg([])
    assert cfg.experiment.name == "learn_bioreactor" and cfg.smoke is False
    assert cfg.plant.params.beta != 0.025 and compose_cfg(["variant=beta_up"]).plant.params.beta == 0.025


@pytest.mark.parametrize("key", ["output.checkpoint", "output.figure", "output.tensorboard", "smoke"])
@pytest.mark.parametrize("value", ["maybe", "1", "null_string"])
def test_a_switch_that_is_not_true_or_false_is_refused(key, value):
    cfg = compose_cfg(["experiment=fig3"])
    cfg_key = cfg
    parts = key.split(".")
    for part in parts[:-1]:
        cfg_key = cfg_key[part]
    cfg_key[parts[-1]] = value
    with pytest.raises(ValueError, match=rf"^{key}='{value}': expected true or false$"):
        prepare(cfg)


@pytest.mark.parametrize("form", ["separate", "equals", "short"])
def test_a_yaml_syntax_error_in_a_users_config_folder_is_one_line(tmp_path, capsys, form):
    (tmp_path / "plant").mkdir()
    (tmp_path / "plant" / "good.yaml").write_text("_target_: sdsnet.plants.Bioreactor\n")
    bad = tmp_path / "plant" / "bad.yaml"
    bad.write_text("_target_: sdsnet.plants.Bioreactor\nparams: {gamma: [1.0\n")
    argv = {"separate": ["--config-dir", str(tmp_path)], "equals": [f"--config-dir={tmp_path}"],
            "short": ["-cd", str(tmp_path)]}[form]  # fmt: skip
    with pytest.raises(SystemExit) as info:
        check_user_config_files(["plant=bad", *argv])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err == f"error: {bad}:3:1: expected ',' or ']', but got '<stream end>'\n"


def test_valid_user_config_folders_pass(tmp_path):
    (tmp_path / "plant").mkdir()
    (tmp_path / "plant" / "mine.yaml").write_text("_target_: sdsnet.plants.Bioreactor\n")
    check_user_config_files(["--config-dir", str(tmp_path), "plant=mine"])
    check_user_config_files(["plant=bioreactor"])  # no folder given: nothing to read
