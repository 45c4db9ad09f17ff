# rosdep keys the packages use that ros/rosdistro's rosdep files do not define (checked against
# ros/rosdistro rosdep/base.yaml and python.yaml, 2026-08 snapshot). Add this file as a source:
#   echo "yaml file://$PWD/rosdep/clutch_rig.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-clutch-rig.list
#   rosdep update
# Keys that rosdistro defines (python3-numpy, python3-numba, python3-yaml, python3-matplotlib,
# python3-rosbags-pip, mcap-ros2-support, python3-tqdm, python3-websockets) come from
# rosdistro, not from here.
python3-mcap-pip:           # MCAP reader/writer; no Debian/Ubuntu package
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
  osx:
    pip:
      packages: [mcap]
python3-zstandard:          # mcap's zstd chunk compression
  debian: [python3-zstandard]
  ubuntu: [python3-zstandard]
  osx:
    pip:
      packages: [zstandard]
python3-lz4:                # mcap's lz4 chunk compression
  debian: [python3-lz4]
  ubuntu: [python3-lz4]
  osx:
    pip:
      packages: [lz4]
python3-dask:               # clutch-sweep --dask
  debian: [python3-dask]
  ubuntu: [python3-dask]
  osx:
    pip:
      packages: [dask]
python3-distributed:        # clutch-sweep --dask-scheduler
  debian: [python3-distributed]
  ubuntu: [python3-distributed]
  osx:
    pip:
      packages: [distributed]
python3-plotly-pip:         # HTML reports call to_html(div_id=...), which Debian 12's
  debian:                   # python3-plotly 5.4.1 does not have (tried): pip everywhere
    pip:
      packages: [plotly]
  ubuntu:
    pip:
      packages: [plotly]
  osx:
    pip:
      packages: [plotly]
python3-foxglove-sdk-pip:   # the Foxglove live view (clutch_foxglove); no Debian/Ubuntu package
  debian:
    pip:
      packages: [foxglove-sdk]
  ubuntu:
    pip:
      packages: [foxglove-sdk]
  osx:
    pip:
      packages: [foxglove-sdk]
python3-can-pip:            # CAN buses (clutch_can): python-can; Debian's python3-can is older
  debian:
    pip:
      packages: [python-can]
  ubuntu:
    pip:
      packages: [python-can]
  osx:
    pip:
      packages: [python-can]
python3-cantools-pip:       # the rig's DBC and AUTOSAR E2E (clutch_can)
  debian:
    pip:
      packages: [cantools]
  ubuntu:
    pip:
      packages: [cantools]
  osx:
    pip:
      packages: [cantools]
python3-asammdf-pip:        # MDF4 export and import (clutch_can); no Debian/Ubuntu package
  debian:
    pip:
      packages: [asammdf]
  ubuntu:
    pip:
      packages: [asammdf]
  osx:
    pip:
      packages: [asammdf]
python3-optuna-pip:         # clutch-tune's optimiser; Debian's python3-optuna (3.1.0 in
  debian:                   # apt-cache here) is far older than the pin 5.1.0: pip everywhere
    pip:
      packages: [optuna]
  ubuntu:
    pip:
      packages: [optuna]
  osx:
    pip:
      packages: [optuna]
