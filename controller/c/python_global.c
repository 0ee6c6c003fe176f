/* Linked into a Python controller FMU's binary at build time (controller/build.py), so that a plain C host
 * can load the FMU without LD_PRELOAD: the binary needs the interpreter's library, which the loader maps
 * with it, but in the FMU's local scope; the interpreter's own extension modules (math, numpy, ...) then
 * cannot find its symbols. This constructor puts that library in the global scope (RTLD_NOLOAD: it is
 * mapped already; a Python process, where it is global anyway, sees no change). */
#include <dlfcn.h>

#ifndef PYTHON_LIBRARY
#error "build with -DPYTHON_LIBRARY=\"libpythonX.Y.so.1.0\""
#endif

__attribute__((constructor)) static void python_symbols_global(void)
{
    (void)dlopen(PYTHON_LIBRARY, RTLD_NOW | RTLD_NOLOAD | RTLD_GLOBAL);
}
