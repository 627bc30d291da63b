"""tp_policy_node: an ament_python package that is also a plain setuptools package (pip install -e)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "tp_policy_node"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="TP Robotics",
    maintainer_email="dev@tp-robotics.invalid",
    description="Temporal Policy learning library and the ROS 2 policy node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "policy = tp_policy_node.nodes.policy_node:main",
            "checkpoint_spec = tp_policy_node.serve.checkpoint_spec:main",
        ],
    },
)
