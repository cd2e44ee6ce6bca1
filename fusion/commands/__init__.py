"""The ``fusion`` subcommands' actions, one module per subcommand (``estimate`` serves
``navigate``, ``filter`` and ``smooth``).

Each module has ``run(args)``: the parsed options of :func:`fusion.cli.build_parser` to
one call of the library, its imports at the top. :data:`fusion.cli.COMMANDS` names each
subcommand's module; the command line imports it (``importlib``) only when that subcommand
runs, or when its options are built (``add_arguments`` here for the subcommands whose
option choices are data of their library module: report, validate, export, fleet), so
``fusion smooth`` loads neither the report's figures nor the fleet's Dask.
"""
