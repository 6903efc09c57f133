"""ament_python build of afsmc_pendulum (see package.xml)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "afsmc_pendulum"

CONSOLE_SCRIPTS = [
    "simulate = pendulum_experiment.simulate_cli:main",
    "ensemble = pendulum_ensemble.cli:main",
    "pendulum_sim = pendulum_sim.node:main",
    "afsmc_controller = afsmc_controller.node:main",
    "orbit_reference = upo_planner.reference_node:main",
    "bringup = pendulum_experiment.bringup:main",
    "recorder = pendulum_bag.recorder:main",
    "recover = pendulum_bag.recover:main",
    "player = pendulum_bag.player:main",
    "report = pendulum_experiment.report:main",
    "replay = pendulum_experiment.replay:main",
    "upo_search = upo_planner.cli:search_main",
    "upo_analysis = pendulum_experiment.analysis_cli:analysis_main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["afsmc_common*", "pendulum_sim*", "afsmc_controller*", "upo_planner*",
                                   "pendulum_bag*", "pendulum_experiment*", "pendulum_ensemble*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/config/ensembles", glob("config/ensembles/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    # `colcon test` runs the suite with pytest (colcon looks for pytest among the test extras)
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="afsmc_pendulum maintainers",
    maintainer_email="maintainers@afsmc-pendulum.org",
    description="AFSMC of a chaotic pendulum on ROS 2 Jazzy",
    license="Apache-2.0",
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
