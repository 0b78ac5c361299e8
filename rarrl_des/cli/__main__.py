"""``python -m rarrl_des.cli``: the ``rarrl-des`` command."""

from . import main

main()
