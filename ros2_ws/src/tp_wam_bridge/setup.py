"""tp_wam_bridge: an ament_python package that is also a plain setuptools package (pip install -e)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "tp_wam_bridge"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    # YAML defaults that live beside their modules (cell specs, bridge defaults, simulator configs)
    package_data={package_name: ["specs/*.yaml", "control/*.yaml", "sim/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
        ("share/" + package_name + "/specs", glob(package_name + "/specs/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="TP Robotics",
    maintainer_email="dev@tp-robotics.invalid",
    description="Barrett WAM cell I/O and control: models, simulated cell, teleop, arbitration, executor, hand.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "bag_process = tp_wam_bridge.serve.bag_process:main",
            "bridge = tp_wam_bridge.nodes.bridge_node:main",
            "camera = tp_wam_bridge.nodes.camera_node:main",
            "sim_cell = tp_wam_bridge.nodes.sim_cell_node:main",
        ],
    },
)
