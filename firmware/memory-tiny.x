/* Memory profile "tiny": 128 KB of RAM. The plain plan of a MiLSD model does not fit (CI checks
   that it is rejected at link time); the W=1 row-band streamed pipeline must (CI checks it runs). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}

/* Reserve the stack inside RAM, after .bss/.uninit: a program whose static data and
   stack do not fit fails to link with "region RAM overflowed by N bytes". */
/* The stack's measured high-water mark (firmware/run.sh prints it) is 8,040 bytes for the
   streamed pipeline with the verifier; 10 KB leaves a quarter more. */
_stack_reserve = 10K;
SECTIONS
{
  .stack_reserve (NOLOAD) : ALIGN(8)
  {
    __stack_reserve_start = .;
    . += _stack_reserve;
    __stack_reserve_end = .;
  } > RAM
} INSERT AFTER .uninit;

/* The stack is the reserved region: it grows down from its end toward the statics. */
_stack_start = __stack_reserve_end;
