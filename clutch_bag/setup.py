
from setuptools import find_packages, setup

package_name = "clutch_bag"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/clutch_bag']),
        ('share/clutch_bag', ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="clutch rig maintainers",
    maintainer_email="maintainers@clutch-rig.invalid",
    description="rosbag2-compatible MCAP recorder, player and bag repair for the clutch rig.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'recorder = clutch_bag.recorder:main',
            'player = clutch_bag.player:main',
            'clutch-record = clutch_bag.recorder:main',
            'clutch-play = clutch_bag.player:main',
            'clutch-bag-reindex = clutch_bag.reindex:main'
        ],
    },
)
