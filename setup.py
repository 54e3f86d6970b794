"""Build hook: the wheel carries the bundled scenes and golden images as package data.

Everything else about the package is in pyproject.toml.  ``scenes/`` and
``tests/golden/`` stay where a checkout's user expects them (``prtbake bake
scenes/meshes/rock.ply``; ``prtbake regress --update`` rewrites
``tests/golden``); a wheel has no checkout around it, so ``build_py`` copies
both into ``prtbake/_bundled/``, where :mod:`prtbake.bundled` finds them with
importlib.resources.  An editable install reads the checkout itself.
"""

import os

from setuptools import setup
from setuptools.command.build_py import build_py

#: source folder in the checkout → folder under prtbake/_bundled/ in the wheel
BUNDLED = {"scenes": "scenes", os.path.join("tests", "golden"): "golden"}


class BuildPyWithBundled(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        for src, dst in BUNDLED.items():
            self.copy_tree(src, os.path.join(self.build_lib, "prtbake", "_bundled", dst))


setup(cmdclass={"build_py": BuildPyWithBundled})
