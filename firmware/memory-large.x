/* Memory profile "large": the board's whole 4 MB SSRAM2/3, for runs that only check bit-exactness. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4096K
  RAM   : ORIGIN = 0x20000000, LENGTH = 4096K
}

/* Reserve the stack inside RAM, after .bss/.uninit: a program whose static data and
   stack do not fit fails to link with "region RAM overflowed by N bytes". */
_stack_reserve = 24K;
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
