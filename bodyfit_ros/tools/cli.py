"""Shared entry-point wrapper for the command-line tools.

A tool that meets bad input (a missing file, a malformed bag, a wrong option) exits
non-zero with one line on stderr and no traceback; a Ctrl-C exits 130.
"""

import sys
from collections.abc import Callable, Sequence

from bodyfit_ros.errors import BodyfitError

#: Exit status for an error the tool reported on purpose.
EXIT_ERROR = 2


def one_line(message: str) -> str:
    """``message`` with its line breaks and runs of white space made single spaces.

    Messages of other libraries quoted in an error (a YAML parser's, with the offending
    line under it) would otherwise break the one-line rule.
    """
    return ' '.join(message.split())


def run_tool(name: str, main: Callable[[Sequence[str] | None], int | None],
             argv: Sequence[str] | None = None) -> int:
    """Run a tool's ``main(argv)`` and turn expected failures into one-line errors.

    Parameters
    ----------
    name : str
        The tool's executable name, used as the message prefix.
    main : callable
        ``main(argv) -> int | None``; it raises :class:`BodyfitError` (or ``OSError``) on
        bad input.
    argv : sequence of str, optional
        Arguments without the program name; ``None`` means ``sys.argv[1:]``.

    Returns
    -------
    int
        The process exit status.
    """
    try:
        status = main(argv)
    except BodyfitError as err:
        print(f'{name}: error: {one_line(str(err))}', file=sys.stderr)
        return EXIT_ERROR
    except OSError as err:
        where = f' {err.filename}' if getattr(err, 'filename', None) else ''
        print(f'{name}: error:{where}: {err.strerror or err}', file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f'{name}: interrupted', file=sys.stderr)
        return 130
    return int(status or 0)
