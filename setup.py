"""Package layout (docs/ARCHITECTURE.md, "Layout"): the top-level folders install as parts of `cocoa_db`.

Everything else about the distribution is in pyproject.toml; this file only computes the
package list, so a new subpackage (a folder with an __init__.py) needs no edit here.
"""

from setuptools import find_packages, setup

MAPPED_FOLDERS = {  # folder -> import path
    "generators": "cocoa_db.generators",
    "query": "cocoa_db.query",
    "robot": "cocoa_db.robot",
    "data": "cocoa_db.data",
    "cli": "cocoa_db.cli",
}

package_dir = {"cocoa_db": "cocoa_db", **{name: folder for folder, name in MAPPED_FOLDERS.items()}}
packages = ["cocoa_db"] + [f"cocoa_db.{p}" for p in find_packages("cocoa_db")]
for folder, name in MAPPED_FOLDERS.items():
    packages += [name] + [f"{name}.{p}" for p in find_packages(folder)]

setup(packages=packages, package_dir=package_dir)
