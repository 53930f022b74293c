"""InputError names the settings a caller can change by their names; the CLI shows its options instead."""

from armsight.labeler.errors import InputError


def test_settings_read_as_names_in_python_and_as_options_on_the_command_line():
    exc = InputError("output already exists ($overwrite to replace it; $joint_noise_deg 0.1)", path="out/x")
    assert str(exc) == "out/x: output already exists (overwrite to replace it; joint_noise_deg 0.1)"
    assert exc.worded() == "out/x: output already exists (--overwrite to replace it; --joint-noise-deg 0.1)"
    assert exc.worded(lambda name: f"<{name}>") == "out/x: output already exists (<overwrite> to replace it; " \
                                                    "<joint_noise_deg> 0.1)"
    assert exc.problem == "output already exists (overwrite to replace it; joint_noise_deg 0.1)"


def test_the_cli_spells_a_setting_whose_option_differs():
    from armsight.cli.app import flag_of

    assert flag_of("base_run") == "--from" and flag_of("batch_size") == "--batch-size"
    assert InputError("$transfer needs a base run ($base_run)").worded(flag_of) == \
        "--transfer needs a base run (--from)"
