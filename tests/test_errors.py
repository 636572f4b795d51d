"""Every error class flexarm defines hangs under one of the two roots, and the CLI maps the roots
to their exit codes (2 bad input, 1 failed run) with one line on stderr."""

from __future__ import annotations

import argparse
import importlib
import inspect
import pkgutil

import pytest

import codegen
import hil
import reference
from hil.cli import main as cli
from hil.logs import Interrupted
from reference.errors import BadInputError, FlexarmError, RunFailedError


def defined_exceptions():
    for package in (reference, codegen, hil):
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            module = importlib.import_module(info.name)
            for _, obj in inspect.getmembers(module, inspect.isclass):
                if obj.__module__ == module.__name__ and issubclass(obj, BaseException):
                    yield obj


def test_every_error_class_has_one_of_the_two_roots():
    found = set(defined_exceptions())
    assert len(found) >= 18
    strays = [c.__qualname__ for c in found
              if c not in (FlexarmError, BadInputError, RunFailedError, Interrupted)
              and issubclass(c, BadInputError) == issubclass(c, RunFailedError)]
    assert strays == []


@pytest.mark.parametrize("error, code", [(BadInputError("spec.toml: links[0].mass: expected a "
                                                        "number"), cli.EXIT_BAD_INPUT),
                                         (RunFailedError("the compiler failed"), cli.EXIT_FAILED)])
def test_main_maps_each_root_to_its_exit_code(monkeypatch, capsys, error, code):
    def failing(_args):
        raise error

    parser = argparse.ArgumentParser()
    parser.set_defaults(handler=failing, command="build")
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    assert cli.main([]) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(error) in err and "Traceback" not in err
