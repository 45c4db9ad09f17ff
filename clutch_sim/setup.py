from setuptools import find_packages, setup

package_name = "clutch_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/clutch_sim']),
        ('share/clutch_sim', ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="clutch rig maintainers",
    maintainer_email="maintainers@clutch-rig.invalid",
    description="Offline closed-loop simulation, sweeps and the Monte Carlo of the clutch rig.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'clutch-sim = clutch_sim.simulate:main',
            'clutch-sweep = clutch_sim.sweep:main',
            'clutch-robustness = clutch_sim.robustness:main',
            'clutch-paper-figures = clutch_sim.paper:main',
            'clutch-tune = clutch_sim.tune:main',
        ],
    },
)
