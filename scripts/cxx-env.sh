# Sourced by the build scripts. The `ruckig` crate compiles the Ruckig C++20 library, which includes
# <format>; GCC 12 (Debian 12) has no <format>. Where the compiler lacks it, put the minimal stand-in
# of executor-rs/build-support/cxx-shim on CPLUS_INCLUDE_PATH. The shim is copied to a fixed place
# outside the clone, so the variable's value (which cargo tracks) is the same for every clone on the
# machine and a fresh clone reuses the cached build.
if ! printf '#include <format>\n' | ${CXX:-c++} -std=c++20 -fsyntax-only -x c++ - 2>/dev/null; then
  _shim="$HOME/.cache/ltodo/cxx-shim"
  _src="$(dirname "${BASH_SOURCE[0]}")/../executor-rs/build-support/cxx-shim/format"
  mkdir -p "$_shim"
  cmp -s "$_src" "$_shim/format" || cp "$_src" "$_shim/format"
  export CPLUS_INCLUDE_PATH="$_shim${CPLUS_INCLUDE_PATH:+:$CPLUS_INCLUDE_PATH}"
  unset _shim _src
fi
