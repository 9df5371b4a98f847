"""The subcommands of ``hwdisplay``, one module each (``add_parser(sub)`` adds its parser, ``run(args)`` runs it),
and the option groups, display options and run steps they share (:mod:`.arguments`, :mod:`.displays`,
:mod:`.runs`); :mod:`hwdisplay.cli` assembles the parser and maps errors to exit statuses."""
