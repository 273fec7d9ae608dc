# Entries copied verbatim from ros/rosdistro, rosdep/python.yaml at commit
# 000730dc5f916eb05b15d3f183bd1c17bf1b4722 (BSD-3-Clause, LICENSE.rosdistro.txt): the keys package.xml uses,
# plus python3-scipy for `tyre fit` (issue 15). See SOURCES.md.
python3-hypothesis:
  debian: [python3-hypothesis]
  fedora: [python3-hypothesis]
  gentoo: [dev-python/hypothesis]
  ubuntu: [python3-hypothesis]
python3-matplotlib:
  alpine: [py3-matplotlib]
  arch: [python-matplotlib]
  debian: [python3-matplotlib]
  fedora: [python3-matplotlib]
  gentoo: [dev-python/matplotlib]
  nixos: [python3Packages.matplotlib]
  openembedded: [python3-matplotlib@meta-python]
  opensuse: [python3-matplotlib]
  osx:
    pip:
      depends: [pkg-config, freetype, libpng12-dev]
      packages: [matplotlib]
  rhel:
    '*': ['python%{python3_pkgversion}-matplotlib']
    '7': null
  slackware: [python3-matplotlib]
  ubuntu: [python3-matplotlib]
python3-numpy:
  alpine: [py3-numpy]
  arch: [python-numpy]
  debian: [python3-numpy]
  fedora: [python3-numpy]
  gentoo: [dev-python/numpy]
  nixos: [python3Packages.numpy]
  openembedded: [python3-numpy@openembedded-core]
  opensuse: [python3-numpy]
  rhel: ['python%{python3_pkgversion}-numpy']
  ubuntu: [python3-numpy]
python3-psutil:
  alpine: [py3-psutil]
  arch: [python-psutil]
  debian: [python3-psutil]
  fedora: [python3-psutil]
  gentoo: [dev-python/psutil]
  macports: [py36-psutil]
  nixos: [python3Packages.psutil]
  openembedded: [python3-psutil@meta-python]
  opensuse: [python3-psutil]
  osx:
    pip:
      packages: [psutil]
  rhel: ['python%{python3_pkgversion}-psutil']
  slackware: [psutil]
  ubuntu: [python3-psutil]
python3-pytest:
  alpine: [py3-pytest]
  arch: [python-pytest]
  debian: [python3-pytest]
  fedora: [python3-pytest]
  gentoo: [dev-python/pytest]
  nixos: [pythonPackages.pytest]
  openembedded: [python3-pytest@meta-python]
  opensuse: [python3-pytest]
  osx:
    pip:
      packages: [pytest]
  rhel: ['python%{python3_pkgversion}-pytest']
  ubuntu: [python3-pytest]
python3-pytest-timeout:
  arch: [python-pytest-timeout]
  debian: [python3-pytest-timeout]
  fedora: [python3-pytest-timeout]
  gentoo: [dev-python/pytest-timeout]
  nixos: [python3Packages.pytest-timeout]
  opensuse: [python3-pytest-timeout]
  rhel: ['python%{python3_pkgversion}-pytest-timeout']
  ubuntu: [python3-pytest-timeout]
python3-scipy:
  arch: [python-scipy]
  debian: [python3-scipy]
  fedora: [python3-scipy]
  freebsd: [py37-scipy]
  gentoo: [sci-libs/scipy]
  macports: [py37-scipy]
  nixos: [python3Packages.scipy]
  opensuse: [python3-scipy]
  osx:
    pip:
      depends: [gfortran]
      packages: [scipy]
  rhel: ['python%{python3_pkgversion}-scipy']
  ubuntu: [python3-scipy]
python3-tqdm:
  alpine: [py3-tqdm]
  debian: [python3-tqdm]
  fedora: [python3-tqdm]
  nixos: [python3Packages.tqdm]
  osx:
    pip:
      packages: [tqdm]
  ubuntu:
    '*': [python3-tqdm]
    xenial: null
python3-yaml:
  alpine: [py3-yaml]
  arch: [python-yaml]
  debian: [python3-yaml]
  fedora: [python3-PyYAML]
  gentoo: [dev-python/pyyaml]
  nixos: [python3Packages.pyyaml]
  openembedded: [python3-pyyaml@meta-python]
  opensuse: [python3-PyYAML]
  osx:
    pip:
      packages: [pyyaml]
  rhel: ['python%{python3_pkgversion}-yaml']
  ubuntu: [python3-yaml]
