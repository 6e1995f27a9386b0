# The C99 port of the SSP solver: `make` builds everything for the host into build/ with the
# system cc. Targets:
#   all (default)   build/libssp.a (the port at its default sizes) and the vector runners:
#                   build/ssp_vectors_run      -O2, -ffp-contract=off (no fused multiply-add)
#                   build/ssp_vectors_run_fma  -O2, -ffp-contract=fast (+ -mfma where the CPU has it)
#                   build/ssp_vectors_run_os   -Os, -ffp-contract=off
#                   build/ssp_vectors_run_mut1 / _mut2   deliberate model errors (SSP_MUTATION 1: no
#                   Sagnac term; 2: no light-time factor), which the vector check must catch
#                   build/ssp_node IFACE [--fd]: the port as a SocketCAN node (node/), and
#                   build/libssp_node.so: its core for the host tests (ctypes)
#   check VECTORS=DIR   run each runner on DIR and compare with `ssp-vectors check` (needs the
#                   Python package installed; the mutants must fail)
# Cortex-M (apt: gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm):
#   m7, m4          build/m7/ssp_vectors_run.elf (Cortex-M7, double-precision FPU) and build/m4/...
#                   (Cortex-M4F: single-precision FPU, doubles in software), -O2, semihosting
#   m7-run VECTORS=DIR OUT=FILE    run the vectors on the M7 build under qemu-system-arm
#                   (mps2-an500, -icount shift=0) and write the results file; m4-run on mps2-an386
#   probes          build/{m7,m4}/probe_n{512,1024,2048}.elf: the port as firmware links it, for
#                   arm-none-eabi-size and the stack call graph (-fcallgraph-info=su)
#   clean
CC ?= cc
WARN = -std=c99 -Wall -Wextra -Werror -pedantic
OPT ?= -O2
# x86-64 compilers fuse multiply-adds only when told the CPU has FMA
FMA_ARCH ?= $(shell grep -qw fma /proc/cpuinfo 2>/dev/null && echo -mfma)
BUILD = build
INC = -Iinclude -Isrc -Itools
SRC = $(wildcard src/*.c)
HDR = $(wildcard include/*.h src/*.h tools/*.h)
RUNNERS = $(BUILD)/ssp_vectors_run $(BUILD)/ssp_vectors_run_fma $(BUILD)/ssp_vectors_run_os \
          $(BUILD)/ssp_vectors_run_mut1 $(BUILD)/ssp_vectors_run_mut2

NODE_SRC = node/node_core.c node/ssp_dbc.c node/clock_posix.c
.PHONY: all check clean node
all: $(BUILD)/libssp.a $(RUNNERS) node

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/obj/%.o: src/%.c $(HDR) | $(BUILD)
	mkdir -p $(BUILD)/obj
	$(CC) $(WARN) $(OPT) -ffp-contract=off $(INC) -c $< -o $@

$(BUILD)/libssp.a: $(patsubst src/%.c,$(BUILD)/obj/%.o,$(SRC))
	$(AR) rcs $@ $^

# one runner: the case function compiled at each workspace size the vector set uses (the unity
# build leaves the port's unused entry points unused, hence -Wno-unused-function there only)
define runner
$(BUILD)/ssp_vectors_run$(1): tools/vectors_run.c tools/vectors_case.c $(SRC) $(HDR) | $(BUILD)
	$(CC) $(WARN) $(2) $(INC) -c tools/vectors_run.c -o $(BUILD)/vr$(1).o
	$(CC) $(WARN) -Wno-unused-function $(2) $(INC) -DSSP_N_MAX=2048 -DSSP_K_MAX=4 \
	    -DVEC_RUN_CASE=vec_run_case_n2048_k4 -c tools/vectors_case.c -o $(BUILD)/vc2048$(1).o
	$(CC) $(WARN) -Wno-unused-function $(2) $(INC) -DSSP_N_MAX=16 -DSSP_K_MAX=4 \
	    -DVEC_RUN_CASE=vec_run_case_n16_k4 -c tools/vectors_case.c -o $(BUILD)/vc16$(1).o
	$(CC) -o $$@ $(BUILD)/vr$(1).o $(BUILD)/vc2048$(1).o $(BUILD)/vc16$(1).o -lm
endef
$(eval $(call runner,,$(OPT) -ffp-contract=off))
$(eval $(call runner,_fma,$(OPT) -ffp-contract=fast $(FMA_ARCH)))
$(eval $(call runner,_os,-Os -ffp-contract=off))
$(eval $(call runner,_mut1,$(OPT) -ffp-contract=off -DSSP_MUTATION=1))
$(eval $(call runner,_mut2,$(OPT) -ffp-contract=off -DSSP_MUTATION=2))

# the C port as a SocketCAN node (Linux), and its core as a shared library for the host tests
node: $(BUILD)/ssp_node $(BUILD)/libssp_node.so
$(BUILD)/ssp_node: node/ssp_node.c $(NODE_SRC) $(SRC) $(HDR) node/node_core.h node/ssp_dbc.h | $(BUILD)
	$(CC) $(WARN) $(OPT) -ffp-contract=off $(INC) -Inode -o $@ node/ssp_node.c $(NODE_SRC) $(SRC) -lm
$(BUILD)/libssp_node.so: node/node_host.c $(NODE_SRC) $(SRC) $(HDR) node/node_core.h node/ssp_dbc.h | $(BUILD)
	$(CC) $(WARN) $(OPT) -ffp-contract=off -fPIC -shared $(INC) -Inode -o $@ node/node_host.c $(NODE_SRC) $(SRC) -lm

VECTORS ?= ../../vectors/golden
SSP_VECTORS ?= ssp-vectors
check: $(RUNNERS)
	@for r in ssp_vectors_run ssp_vectors_run_fma ssp_vectors_run_os; do \
	    $(BUILD)/$$r $(VECTORS) > $(BUILD)/$$r.json && $(SSP_VECTORS) check $(VECTORS) $(BUILD)/$$r.json \
	    && echo "$$r: all cases pass" || exit 1; done
	@for r in ssp_vectors_run_mut1 ssp_vectors_run_mut2; do \
	    $(BUILD)/$$r $(VECTORS) > $(BUILD)/$$r.json; \
	    if $(SSP_VECTORS) check $(VECTORS) $(BUILD)/$$r.json > $(BUILD)/$$r.check; then \
	        echo "$$r: the mutant passed the vectors"; exit 1; \
	    else echo "$$r: caught: $$(tail -1 $(BUILD)/$$r.check)"; fi; done

# ---- Cortex-M -------------------------------------------------------------------------
CROSS ?= arm-none-eabi-
QEMU ?= qemu-system-arm
CM_FLAGS_m7 = -mcpu=cortex-m7 -mfpu=fpv5-d16 -mfloat-abi=hard -mthumb
CM_FLAGS_m4 = -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -mthumb
CM_BOARD_m7 = mps2-an500
CM_BOARD_m4 = mps2-an386
# -ffp-contract=fast: what a firmware build gets outside ISO mode (the M7's FPU fuses double
# multiply-adds); the vectors' tolerances allow it
CM_OPT ?= -O2 -ffp-contract=fast
CM_LINK = --specs=rdimon.specs -T cortex-m/mps2.ld -Wl,--gc-sections
PROBE_N_MAX = 512 1024 2048
.PHONY: m7 m4 m7-run m4-run probes

define cortex_m
$(BUILD)/$(1)/startup.o: cortex-m/startup.c cortex-m/cm_timer.h
	mkdir -p $(BUILD)/$(1)
	$(CROSS)gcc -std=c99 -Wall -Wextra -Werror $(CM_FLAGS_$(1)) $(CM_OPT) -Icortex-m -c $$< -o $$@
$(BUILD)/$(1)/ssp_vectors_run.elf: $(BUILD)/$(1)/startup.o tools/vectors_run.c tools/vectors_case.c $(SRC) $(HDR)
	$(CROSS)gcc $(WARN) $(CM_FLAGS_$(1)) $(CM_OPT) $(INC) -Icortex-m -DVEC_ON_TARGET -c tools/vectors_run.c \
	    -o $(BUILD)/$(1)/vr.o
	$(CROSS)gcc $(WARN) -Wno-unused-function $(CM_FLAGS_$(1)) $(CM_OPT) $(INC) -Icortex-m -DVEC_ON_TARGET \
	    -DSSP_N_MAX=2048 -DSSP_K_MAX=4 -DVEC_RUN_CASE=vec_run_case_n2048_k4 -c tools/vectors_case.c -o $(BUILD)/$(1)/vc2048.o
	$(CROSS)gcc $(WARN) -Wno-unused-function $(CM_FLAGS_$(1)) $(CM_OPT) $(INC) -Icortex-m -DVEC_ON_TARGET \
	    -DSSP_N_MAX=16 -DSSP_K_MAX=4 -DVEC_RUN_CASE=vec_run_case_n16_k4 -c tools/vectors_case.c -o $(BUILD)/$(1)/vc16.o
	$(CROSS)gcc $(CM_FLAGS_$(1)) $(CM_LINK) -o $$@ $(BUILD)/$(1)/startup.o $(BUILD)/$(1)/vr.o \
	    $(BUILD)/$(1)/vc2048.o $(BUILD)/$(1)/vc16.o -lm
$(1): $(BUILD)/$(1)/ssp_vectors_run.elf
$(1)-run: $(BUILD)/$(1)/ssp_vectors_run.elf
	@test -n "$(OUT)" || { echo "usage: make $(1)-run VECTORS=DIR OUT=FILE"; exit 2; }
	$(QEMU) -M $(CM_BOARD_$(1)) -nographic -monitor none -serial none -icount shift=0 \
	    -semihosting-config enable=on,target=native,arg=ssp_vectors_run,arg=$(VECTORS) \
	    -kernel $(BUILD)/$(1)/ssp_vectors_run.elf > $(OUT)
probes: $(foreach n,$(PROBE_N_MAX),$(BUILD)/$(1)/probe_n$(n).elf)
endef
$(foreach t,m7 m4,$(eval $(call cortex_m,$(t))))

# the port's sources compiled one by one, as a firmware build would, with their stack usage and
# call graph (build/T/probe_nN/*.ci)
define probe
$(BUILD)/$(1)/probe_n$(2).elf: $(BUILD)/$(1)/startup.o cortex-m/firmware_probe.c $(SRC) $(HDR)
	mkdir -p $(BUILD)/$(1)/probe_n$(2)
	cd $(BUILD)/$(1)/probe_n$(2) && for f in $(abspath $(SRC)) $(abspath cortex-m/firmware_probe.c); do \
	    $(CROSS)gcc $(WARN) $(CM_FLAGS_$(1)) $(CM_OPT) $(addprefix -I,$(abspath include src)) -DSSP_N_MAX=$(2) \
	        -fcallgraph-info=su -c $$$$f || exit 1; done
	$(CROSS)gcc $(CM_FLAGS_$(1)) $(CM_LINK) -Wl,--defsym=HEAP_SIZE=0 -Wl,--defsym=STACK_SIZE=0 -o $$@ \
	    $(BUILD)/$(1)/startup.o $(BUILD)/$(1)/probe_n$(2)/*.o -lm
endef
$(foreach t,m7 m4,$(foreach n,$(PROBE_N_MAX),$(eval $(call probe,$(t),$(n)))))

clean:
	rm -rf $(BUILD)
