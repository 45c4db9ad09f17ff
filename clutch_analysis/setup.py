from setuptools import find_packages, setup

package_name = "clutch_analysis"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/clutch_analysis']),
        ('share/clutch_analysis', ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="clutch rig maintainers",
    maintainer_email="maintainers@clutch-rig.invalid",
    description="Launch metrics and run reports (text, PNG, HTML) of the clutch rig's bags.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'report = clutch_analysis.report:main',
            'clutch-report = clutch_analysis.report:main',
        ],
    },
)
