
from setuptools import find_packages, setup

package_name = "clutch_controller"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/clutch_controller']),
        ('share/clutch_controller', ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="clutch rig maintainers",
    maintainer_email="maintainers@clutch-rig.invalid",
    description="Decoupling clutch-engagement controller with live-tunable PID gains.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'controller_node = clutch_controller.controller_node:main',
            'clutch-controller = clutch_controller.controller_node:main'
        ],
    },
)
