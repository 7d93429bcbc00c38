# voxtet build.
#
#   make            debug build with AddressSanitizer + UBSan (what the tests use)
#   make test       install missing Debian packages (as root), build, run every test
#   make run        build and start voxtetd on loopback with an embedded data dir
#   make release    optimised build for benchmarks (MODE=release)
#   make bench      benchmarks (release build), tables on stdout (the paper's
#                   experiments, then the PostgreSQL cluster: tests/bench/cluster.sh)
#   make tsan       thread-sanitizer build of the tests
#   make format / format-check
#
# Outputs go under build/$(MODE)/.  Sources are discovered by folder:
#   core/*.c, core/*.cc      -> libvoxtet.a   (the library, prefix vt_; the .cc
#                               files are the C++ behind a C header: DCMTK)
#   server/*.c, server/*.cc, api/*.c -> libvoxsrv.a (except the two mains and cmd_*.c)
#   server/voxtet.c + server/cmd_*.c -> voxtet  (offline tool)
#   server/voxtetd.c         -> voxtetd       (job server)
#   tests/core/*_test.c, tests/server/*_test.c -> one cmocka binary each

MODE ?= debug
B := build/$(MODE)

# Provenance (server/version.h): the version of the sources and the build,
# `git describe` of this checkout; outside one, set BUILD_ID=... or it is
# "unknown".  build-id is rewritten only when the value changes, so only
# server/version.o is recompiled after a commit.
VERSION := 0.1.0
ifeq ($(origin BUILD_ID),undefined)
  BUILD_ID := $(shell git describe --always --dirty 2>/dev/null)
endif
ifeq ($(strip $(BUILD_ID)),)
  BUILD_ID := unknown
endif

CC ?= cc
CXX ?= c++
PKGS := libmicrohttpd jansson sqlite3 libpq uuid zlib cairo libcurl
PKG_CFLAGS = $(shell pkg-config --cflags $(PKGS) 2>/dev/null)
PKG_LIBS = $(shell pkg-config --libs $(PKGS) 2>/dev/null)

WARN := -std=c11 -Wall -Wextra -Wpedantic -Werror -Wshadow -Wstrict-prototypes \
        -Wmissing-prototypes -Wformat=2 -Wvla
CPPFLAGS_ALL := -D_POSIX_C_SOURCE=200809L -D_DEFAULT_SOURCE -I. -Icore -Iserver -Iapi \
        -I/usr/include/nifti
ifeq ($(MODE),release)
  OPT := -O3 -g -DNDEBUG
  SAN :=
else ifeq ($(MODE),prof)
  OPT := -O3 -g -fno-omit-frame-pointer -DNDEBUG
  SAN :=
else ifeq ($(MODE),tsan)
  OPT := -O1 -g
  SAN := -fsanitize=thread
else
  OPT := -O1 -g -fno-omit-frame-pointer
  SAN := -fsanitize=address,undefined -fno-sanitize-recover=all
endif

CFLAGS_ALL := $(WARN) $(OPT) $(SAN) -pthread -MMD -MP
CXXWARN := -std=c++17 -Wall -Wextra -Werror -Wshadow -Wformat=2
CXXFLAGS_ALL := $(CXXWARN) $(OPT) $(SAN) -pthread -MMD -MP
LDFLAGS_ALL := $(SAN) -pthread
# DCMTK (DICOM series, core/dicom_dcmtk.cc; the receiver, server/dicomscp.cc):
# its pkg-config file names packages Debian does not ship, hence the list.
LIBS_DCMTK := -ldcmjpls -ldcmtkcharls -ldcmjpeg -lijg8 -lijg12 -lijg16 -ldcmimgle \
        -ldcmdata -loflog -lofstd -lstdc++
LIBS_CORE := -lnifti2 -lznz -lz $(shell pkg-config --libs cairo 2>/dev/null) \
        $(LIBS_DCMTK) -lm
LIBS_SRV := $(PKG_LIBS) -ldcmnet -larchive $(LIBS_CORE)

CORE_SRC := $(sort $(wildcard core/*.c core/*.cc))
SRV_SRC := $(filter-out server/voxtet.c server/voxtetd.c server/cmd_%.c,\
             $(sort $(wildcard server/*.c server/*.cc))) $(sort $(wildcard api/*.c))
CMD_SRC := $(sort $(wildcard server/cmd_*.c))
CORE_TESTS := $(patsubst tests/core/%.c,$(B)/tests/core/%,$(wildcard tests/core/*_test.c))
SRV_TESTS := $(patsubst tests/server/%.c,$(B)/tests/server/%,$(wildcard tests/server/*_test.c))
BENCH_SRC := $(wildcard tests/bench/*_bench.c)
BENCHES := $(patsubst tests/bench/%.c,$(B)/tests/bench/%,$(BENCH_SRC))

CORE_OBJ := $(patsubst %,$(B)/%.o,$(basename $(CORE_SRC)))
SRV_OBJ := $(patsubst %,$(B)/%.o,$(basename $(SRV_SRC)))
CMD_OBJ := $(patsubst %.c,$(B)/%.o,$(CMD_SRC))

.PHONY: all deps test release bench run tsan format format-check clean valgrind

all: $(B)/voxtet $(B)/voxtetd $(CORE_TESTS) $(SRV_TESTS)

$(B)/%.o: %.c
	@mkdir -p $(dir $@)
	@echo "CC $<"
	@$(CC) $(CPPFLAGS_ALL) $(PKG_CFLAGS) $(CFLAGS_ALL) -c $< -o $@

$(B)/%.o: %.cc
	@mkdir -p $(dir $@)
	@echo "CXX $<"
	@$(CXX) $(CPPFLAGS_ALL) $(CXXFLAGS_ALL) -c $< -o $@

# The dashboard's files are embedded into this object (api/ui.c, .incbin).
UI_FILES := $(wildcard api/ui/*.html api/ui/*.js api/ui/*.css api/ui/*.svg api/ui/vendor/*.js \
              api/ui/vendor/*.css)
$(B)/api/ui.o: $(UI_FILES)
# ... and the OpenAPI document's bodies into this one (api/openapi.c).
$(B)/api/openapi.o: api/openapi.json

$(B)/build-id: FORCE
	@mkdir -p $(dir $@)
	@echo '$(BUILD_ID)' | cmp -s - $@ || echo '$(BUILD_ID)' >$@
$(B)/server/version.o: $(B)/build-id
$(B)/server/version.o: CPPFLAGS_ALL += -DVOXTET_VERSION='"$(VERSION)"' \
        -DVOXTET_BUILD='"$(BUILD_ID)"'

.PHONY: FORCE
FORCE:

$(B)/libvoxtet.a: $(CORE_OBJ)
	@rm -f $@
	ar rcs $@ $^

$(B)/libvoxsrv.a: $(SRV_OBJ)
	@rm -f $@
	ar rcs $@ $^

$(B)/voxtet: $(B)/server/voxtet.o $(CMD_OBJ) $(B)/libvoxsrv.a $(B)/libvoxtet.a
	$(CC) $(LDFLAGS_ALL) -o $@ $^ $(LIBS_SRV)

$(B)/voxtetd: $(B)/server/voxtetd.o $(B)/libvoxsrv.a $(B)/libvoxtet.a
	$(CC) $(LDFLAGS_ALL) -o $@ $^ $(LIBS_SRV)

$(B)/tests/core/%: $(B)/tests/core/%.o $(B)/libvoxtet.a
	$(CC) $(LDFLAGS_ALL) -o $@ $^ -lcmocka $(LIBS_CORE)

$(B)/tests/server/%: $(B)/tests/server/%.o $(B)/libvoxsrv.a $(B)/libvoxtet.a
	$(CC) $(LDFLAGS_ALL) -o $@ $^ -lcmocka $(LIBS_SRV)

$(B)/tests/bench/%: $(B)/tests/bench/%.o $(B)/libvoxsrv.a $(B)/libvoxtet.a
	$(CC) $(LDFLAGS_ALL) -o $@ $^ $(LIBS_SRV)

deps:
	@sh deploy/deps.sh

# The builds the targets below start use every core unless make was given
# its own -j.
JOBS ?= $(shell nproc 2>/dev/null || echo 1)
PAR = $(if $(filter -j%,$(MAKEFLAGS)),,-j$(JOBS))

test: deps
	@$(MAKE) --no-print-directory $(PAR) all MODE=debug
	@sh tests/run.sh build/debug

release:
	@$(MAKE) --no-print-directory MODE=release build/release/voxtet build/release/voxtetd

bench: deps
	@$(MAKE) --no-print-directory $(PAR) MODE=release build/release/voxtet build/release/voxtetd \
	  $(patsubst tests/bench/%.c,build/release/tests/bench/%,$(BENCH_SRC))
	@sh tests/bench/run.sh build/release
	@sh tests/bench/cluster.sh build/release

run: deps
	@$(MAKE) --no-print-directory $(PAR) MODE=release build/release/voxtet build/release/voxtetd
	@sh deploy/run-dev.sh build/release

tsan:
	@$(MAKE) --no-print-directory all MODE=tsan

valgrind:
	@$(MAKE) --no-print-directory all MODE=release
	@for t in build/release/tests/core/*_test; do \
	  valgrind -q --error-exitcode=1 --leak-check=full $$t || exit 1; done

format:
	clang-format -i core/*.[ch] server/*.[ch] api/*.[ch] tests/*/*.c

format-check:
	clang-format --dry-run --Werror core/*.[ch] server/*.[ch] api/*.[ch] tests/*/*.c

clean:
	rm -rf build

-include $(shell find build -name '*.d' 2>/dev/null)

# ---- fuzzing (tests/fuzz/*_fuzz.c, libFuzzer) ----
#   make fuzz [FUZZ_SECONDS=60]   builds build/fuzz/ with clang, runs each target
# The libraries are built by the ordinary rules with clang's coverage and
# sanitizers (fuzzer-no-link) and warnings left to the debug build; each
# target links libFuzzer's main (with clang++: the DCMTK code is C++ and
# UBSan's C++ runtime comes with that driver).  Crashes land in build/fuzz/artifacts/.
FUZZ_SECONDS ?= 60
FUZZ_CC ?= clang
FUZZ_CXX ?= clang++
FUZZ_SAN := -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=all
FUZZ_TARGETS := $(patsubst tests/fuzz/%.c,build/fuzz/tests/fuzz/%,$(wildcard tests/fuzz/*_fuzz.c))

.PHONY: fuzz fuzz-build install

fuzz-build:
	@command -v $(FUZZ_CC) >/dev/null && \
	  ls /usr/lib/llvm-*/lib/clang/*/lib/linux/libclang_rt.fuzzer-x86_64.a >/dev/null 2>&1 || \
	  { echo "fuzz: needs clang with libFuzzer: apt-get install clang libclang-rt-14-dev"; exit 1; }
	@mkdir -p build/fuzz/tests/fuzz
	@$(MAKE) --no-print-directory MODE=fuzz CC=$(FUZZ_CC) CXX=$(FUZZ_CXX) WARN=-std=c11 CXXWARN=-std=c++17 \
	  OPT="-O1 -g -fno-omit-frame-pointer" SAN="$(FUZZ_SAN)" \
	  build/fuzz/libvoxsrv.a build/fuzz/libvoxtet.a
	@for t in $(FUZZ_TARGETS); do \
	  echo "FUZZ-LD $$t"; \
	  $(FUZZ_CC) -std=c11 -O1 -g $(CPPFLAGS_ALL) -Itests/fuzz $(PKG_CFLAGS) \
	    -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -pthread \
	    -c -o $$t.o tests/fuzz/$$(basename $$t).c && \
	  $(FUZZ_CXX) -fsanitize=fuzzer,address,undefined -pthread -o $$t $$t.o \
	    build/fuzz/libvoxsrv.a build/fuzz/libvoxtet.a $(LIBS_SRV) || exit 1; \
	done

fuzz: deps
	@$(MAKE) --no-print-directory fuzz-build
	@sh tests/fuzz/run.sh build/fuzz $(FUZZ_SECONDS)

# ---- install ----
#   make install [PREFIX=/usr/local] [DESTDIR=] [SYSCONFDIR=/etc] [INSTALL_MODE=release]
# Binaries in PREFIX/bin (voxtetd carries the dashboard's files), the schema in PREFIX/share/voxtet/migrations (where
# voxtetd looks beside its binary), the README in PREFIX/share/doc/voxtet,
# the systemd unit in PREFIX/lib/systemd/system (@PREFIX@ filled in), and
# SYSCONFDIR/voxtet/voxtetd.env unless one exists (configuration is kept).
PREFIX ?= /usr/local
SYSCONFDIR ?= /etc
INSTALL_MODE ?= release

install:
	@$(MAKE) --no-print-directory MODE=$(INSTALL_MODE) \
	  build/$(INSTALL_MODE)/voxtet build/$(INSTALL_MODE)/voxtetd
	install -d $(DESTDIR)$(PREFIX)/bin $(DESTDIR)$(PREFIX)/share/voxtet/migrations/postgresql \
	  $(DESTDIR)$(PREFIX)/share/doc/voxtet $(DESTDIR)$(PREFIX)/lib/systemd/system \
	  $(DESTDIR)$(SYSCONFDIR)/voxtet
	install -m 0755 build/$(INSTALL_MODE)/voxtet build/$(INSTALL_MODE)/voxtetd \
	  $(DESTDIR)$(PREFIX)/bin/
	install -m 0644 migrations/*.sql $(DESTDIR)$(PREFIX)/share/voxtet/migrations/
	install -m 0644 migrations/postgresql/*.sql \
	  $(DESTDIR)$(PREFIX)/share/voxtet/migrations/postgresql/
	install -m 0644 README.md $(DESTDIR)$(PREFIX)/share/doc/voxtet/
	sed 's|@PREFIX@|$(PREFIX)|g' deploy/voxtetd.service \
	  >$(DESTDIR)$(PREFIX)/lib/systemd/system/voxtetd.service
	chmod 0644 $(DESTDIR)$(PREFIX)/lib/systemd/system/voxtetd.service
	@if [ -e $(DESTDIR)$(SYSCONFDIR)/voxtet/voxtetd.env ]; then \
	  echo "keeping $(DESTDIR)$(SYSCONFDIR)/voxtet/voxtetd.env"; \
	else \
	  install -m 0640 deploy/voxtetd.env $(DESTDIR)$(SYSCONFDIR)/voxtet/voxtetd.env; \
	fi
