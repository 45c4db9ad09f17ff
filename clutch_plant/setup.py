
from setuptools import find_packages, setup

package_name = "clutch_plant"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/clutch_plant']),
        ('share/clutch_plant', ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="clutch rig maintainers",
    maintainer_email="maintainers@clutch-rig.invalid",
    description="Driveline plant simulator of the clutch rig (numba kernel + rclpy node).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'plant_node = clutch_plant.plant_node:main',
            'clutch-plant = clutch_plant.plant_node:main'
        ],
    },
)
