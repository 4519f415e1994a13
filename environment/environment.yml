# Conda environment for users of dapuzzo_nb (the pinned lock for `make` is requirements-lock.txt).
name: dapuzzo_nb
channels:
  - conda-forge
dependencies:
  - python>=3.11,<3.14
  - numpy>=1.26,<3
  - scipy>=1.11,<2
  - numba>=0.59,<1
  - scikit-image>=0.22,<1
  - pandas>=2.1,<4
  - pyvista>=0.43,<1
  - matplotlib>=3.8,<4
  - ipywidgets>=8.1,<9
  - ipympl>=0.9,<1
  - jupyterlab>=4.0,<5
  - papermill>=2.5,<3
  - tqdm>=4.66,<5
  - pyarrow>=15
  - av>=12
  - dask>=2024.1
  - distributed>=2024.1
  - pytest>=8
  - pip
  - pip:
      - opencv-python-headless>=4.8,<6   # the only OpenCV wheel: never add conda's opencv beside it
      - nbmake>=1.5
      - c3d>=0.5
      - pyvista[jupyter]>=0.43
      - playwright>=1.40   # driven with Debian's chromium (make browser-setup)
      - pytest-xdist>=3.5
      - hypothesis>=6.90
      - -e ..
