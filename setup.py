"""Map the layer folders onto ``phenorig.*`` import names (ARCHITECTURE.md, Layout).

Each top-level folder is one layer; installing never creates top-level modules called ``store``,
``drivers``... Sub-packages are discovered so that a new folder inside a layer needs no edit here.
"""

from setuptools import find_packages, setup

LAYERS = {
    "phenorig": "phenorig",
    "phenorig.store": "store",
    "phenorig.drivers": "drivers",
    "phenorig.daemon": "daemon",
    "phenorig.analysis": "analysis",
    "phenorig.sim": "sim",
}

packages: list[str] = []
package_dir: dict[str, str] = {}
for name, folder in LAYERS.items():
    package_dir[name] = folder
    packages.append(name)
    for sub in find_packages(where=folder, exclude=["tests", "tests.*"]):
        packages.append(f"{name}.{sub}")
        package_dir[f"{name}.{sub}"] = f"{folder}/{sub.replace('.', '/')}"

setup(packages=packages, package_dir=package_dir, package_data={"phenorig.drivers": ["data/*"], "phenorig.sim": ["data/*"]})
