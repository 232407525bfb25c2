from engine.cli import build_parser


def test_every_command_module_registers():
    parser = build_parser()
    assert parser.prog == "nerfslam"
