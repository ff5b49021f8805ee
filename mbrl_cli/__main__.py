from mbrl_cli.cli import main

main()
