"""Reading the project's YAML inputs with one-line errors (clicks, parameters, shapes, bodies)."""

from pathlib import Path

import yaml

from bodyfit_ros.errors import BodyfitError, InputError


def read_yaml(path, what: str, error: type[BodyfitError] = InputError):
    """The YAML document of a file.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file should be, for the messages (e.g. ``'clicks'``).
    error : type
        The error raised, a :class:`~bodyfit_ros.errors.BodyfitError`.

    Returns
    -------
    object
        The document (any YAML value; the caller checks its form).

    Raises
    ------
    error
        The file cannot be read, is not text, or is not valid YAML; one line naming it.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except UnicodeDecodeError:
        raise error(f'{what}: {path} is not a text file') from None
    except OSError as err:
        raise error(f'{what}: cannot read {path}: {err.strerror}') from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise error(f'{what}: {path} is not valid YAML ({first})') from None
