# Packaging test: `cmake --install` this build into a temporary prefix, then build and run a
# small consumer program against the installed tree twice, once through find_package(palmtree)
# and once through pkg-config (see run_packaging_test.cmake). Needs the runtime built first (a
# full build does that); runs in well under a minute.
find_program(PALMTREE_PKG_CONFIG pkg-config)
# The emulator is a list (qemu-aarch64;-L;/usr/aarch64-linux-gnu): pass it as one argument.
string(REPLACE ";" "|" _pt_emulator "${CMAKE_CROSSCOMPILING_EMULATOR}")
add_test(NAME "packaging: install, then build a consumer with find_package and pkg-config"
         COMMAND ${CMAKE_COMMAND}
                 -DBUILD_DIR=${CMAKE_BINARY_DIR}
                 -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/work
                 -DCONSUMER_DIR=${CMAKE_CURRENT_SOURCE_DIR}/consumer
                 -DGENERATOR=${CMAKE_GENERATOR}
                 -DCXX=${CMAKE_CXX_COMPILER}
                 -DPKG_CONFIG=${PALMTREE_PKG_CONFIG}
                 -DEMULATOR=${_pt_emulator}
                 -DTOOLCHAIN=${CMAKE_TOOLCHAIN_FILE}
                 -DSANITIZE=${PALMTREE_SANITIZE}
                 -P ${CMAKE_CURRENT_SOURCE_DIR}/run_packaging_test.cmake)
set_tests_properties("packaging: install, then build a consumer with find_package and pkg-config"
                     PROPERTIES TIMEOUT 300)
