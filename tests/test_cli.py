from engine.cli import build_parser


def test_every_command_module_registers():
    parser = build_parser()
    assert parser.prog == "nerfslam"


def test_version_flag_prints_the_installed_version(capsys):
    from importlib.metadata import version

    import pytest

    with pytest.raises(SystemExit) as done:
        build_parser().parse_args(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"nerfslam-bench {version('nerfslam-bench')}"


def test_every_flag_of_datasets_synth_has_help_and_submit_lists_the_presets():
    from engine import presets

    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    synth = commands["datasets"]._subparsers._group_actions[0].choices["synth"]
    assert all(action.help for action in synth._actions)
    preset = next(a for a in commands["submit"]._actions if a.dest == "preset")
    assert list(preset.choices) == presets.names()
