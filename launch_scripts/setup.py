from glob import glob

from setuptools import find_packages, setup

package_name = "launch_scripts"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/launch_scripts']),
        ('share/launch_scripts', ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="clutch rig maintainers",
    maintainer_email="maintainers@clutch-rig.invalid",
    description="Launch files and the rig launcher of the clutch rig.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'rig = launch_scripts.rig:main',
            'clutch-rig = launch_scripts.rig:main',
            'clutch-param = launch_scripts.param:main',
            'one_process_rig = launch_scripts.one_process:main',
        ],
    },
)
