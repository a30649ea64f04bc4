# The generated controller: libimpc.a, and the example closed loop (./example > run.csv).
# Needs a C99 compiler and libm; DAQP (daqp/) is the QP solver.
CC ?= cc
CFLAGS ?= -O2
ALL_CFLAGS = $(CFLAGS) -std=c99 -D_POSIX_C_SOURCE=199309L -Idaqp/include
SOURCES = impc_core.c impc_model.c impc_functions.c
OBJECTS = $(SOURCES:.c=.o)
DAQP = daqp/lib/libdaqpstat.a

all: libimpc.a example

%.o: %.c impc.h impc_def.h
	$(CC) $(ALL_CFLAGS) -c $< -o $@

libimpc.a: $(OBJECTS)
	ar rcs $@ $(OBJECTS)

example: example_main.c impc_example.h libimpc.a
	$(CC) $(ALL_CFLAGS) example_main.c libimpc.a $(DAQP) -lm -o $@

# The example with every allocation counted while stepping (GNU ld's --wrap): must be 0.
check: example_main.c impc_example.h $(SOURCES)
	$(CC) $(ALL_CFLAGS) -DIMPC_COUNT_ALLOCATIONS example_main.c $(SOURCES) $(DAQP) -lm \
		-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc,--wrap=free -o example-check
	./example-check > /dev/null

clean:
	rm -f $(OBJECTS) libimpc.a example example-check

.PHONY: all check clean
