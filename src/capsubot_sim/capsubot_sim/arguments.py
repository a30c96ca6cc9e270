"""The --model FILE option of every `capsubot` subcommand that uses the model (argparse).

Here, not in capsubot_common with the other shared arguments: loading a model file needs
capsubot_sim.model, and capsubot_common sits below capsubot_sim (it imports no package of
the suite). Nor inside capsubot_sim.model: importing this module must stay cheap (importing the model
package imports numba and its kernels, and `capsubot --help` imports the module of every
subcommand), so the model is imported only when a file is loaded.
"""
from __future__ import annotations

import argparse
import sys


def add_model_argument(parser: argparse.ArgumentParser, what: str = 'the model') -> None:
    """--model FILE: the one model-file option of every command that uses the model."""
    parser.add_argument('--model', default=None, metavar='FILE',
                        help=f'model file for {what} (YAML, a model: mapping in SI units, as '
                             '`capsubot identify --out` writes); default: Table 1, ideal solenoid')


def load_model_argument(path: str | None, command: str):
    """ModelParams of a --model FILE (Table 1 when None); prints the error and returns None when invalid."""
    from capsubot_sim.model import ModelFileError, ModelParams, load_model_file
    if path is None:
        return ModelParams()
    try:
        return load_model_file(path)
    except ModelFileError as error:
        print(f'{command}: --model: {error}', file=sys.stderr)
        return None
