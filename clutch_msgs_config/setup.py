from glob import glob

from setuptools import find_packages, setup

package_name = "clutch_msgs_config"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ['config/*.yaml', 'config/*.xml', 'config/scenarios/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/clutch_msgs_config']),
        ('share/clutch_msgs_config', ['package.xml']),
        ('share/' + package_name + '/config', glob(package_name + '/config/*.yaml')
         + glob(package_name + '/config/*.xml')),
        ("share/" + package_name + "/config/scenarios",
         glob(package_name + "/config/scenarios/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="clutch rig maintainers",
    maintainer_email="maintainers@clutch-rig.invalid",
    description="Clutch rig interface contract: topics, QoS, units, parameter schema, YAML.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [

        ],
    },
)
