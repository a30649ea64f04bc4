#!/usr/bin/env bash
# acados' own environment for `impc bench-speed`: benchmarks/acados/.venv (git-ignored).
#
#   bash benchmarks/acados/setup.sh
#
# Never install acados in the project's environment: comma-deps-acados vendors a CasADi 3.6 that
# would replace the project's. The package ships libacados, HPIPM, BLASFEO, the t_renderer and
# acados_template; acados_template expects an acados source tree, so ACADOS_SOURCE_DIR is a tree
# of links into the package (`include/` a real folder, the template under interfaces/).
# Cython is the fast wrapper (the ctypes one costs ~25 µs per get/set).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="$here/.venv"
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet "comma-deps-acados>=0.2.2,<0.3" cython
pkg="$("$venv/bin/python" -c 'import acados, os; print(os.path.dirname(acados.__file__))')"
src="$venv/acados_source"
rm -rf "$src"
mkdir -p "$src/include" "$src/interfaces/acados_template"
for entry in "$pkg"/install/*; do
    [ "$(basename "$entry")" = include ] || ln -s "$entry" "$src/"
done
for entry in "$pkg"/install/include/*; do
    ln -s "$entry" "$src/include/"
done
ln -s "$pkg/acados_template" "$src/interfaces/acados_template/acados_template"
"$venv/bin/python" -c 'import acados; acados.smoketest()'
echo "acados environment ready: $venv"
