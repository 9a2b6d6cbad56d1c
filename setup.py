"""ament_python package definition; also installable with pip (see requirements.txt)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "isolation_monitor"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "benchmarks"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config/facilities", glob("config/facilities/*.yaml")),
        (f"share/{PACKAGE}/bags", glob("bags/*.mcap") + glob("bags/*.json") + glob("bags/*.md")),
        (f"share/{PACKAGE}/bags/shaker_run", glob("bags/shaker_run/*")),
    ],
    install_requires=["setuptools"],
    # `analyze --scheduler` identifies an archive's recordings on a Dask cluster (an existing distributed engine).
    extras_require={"dask": ["distributed>=2024.1"]},
    zip_safe=True,
    maintainer="isolation_monitor developers",
    maintainer_email="isolation-monitor@example.org",
    description="Rigid-body isolation model, operational modal identification and diagnostics for ROS 2.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "isolation-monitor = isolation_monitor.cli:main",
            "rigid_body_model = isolation_monitor.ros.entry:rigid_body_model",
            "modal_identifier = isolation_monitor.ros.entry:modal_identifier",
            "deviation_monitor = isolation_monitor.ros.entry:deviation_monitor",
            "simulator = isolation_monitor.ros.entry:simulator",
        ],
    },
)
