from glob import glob

from setuptools import find_packages, setup

package_name = "clutch_can"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["dbc/*.dbc"]},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/clutch_can']),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/dbc', glob('clutch_can/dbc/*.dbc')),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="clutch rig maintainers",
    maintainer_email="maintainers@clutch-rig.invalid",
    description="The clutch rig on a CAN bus: DBC, bridge node, rig emulator, MDF4/CAN-log "
                "export and import.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "clutch-can-dbc = clutch_can.dbc:main",
            "can_bridge = clutch_can.bridge_node:main",
            "clutch-can-bridge = clutch_can.bridge_node:main",
            "clutch-can-bench = clutch_can.can_bench:main",
            "clutch-export = clutch_can.export:main",
            "clutch-import = clutch_can.importer:main",
        ],
    },
)
