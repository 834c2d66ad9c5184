/* Memory map of the firmware on QEMU mps3-an547 (Cortex-M55 in the SSE-300 subsystem). The core
 * boots Secure with the SAU off: everything through the Secure aliases, no MPC or PPC set up
 * (the firmware runs privileged). cortex-m-rt's link.x includes this file.
 *
 * FLASH  code in the ITCM at its Secure alias 0x1000_0000 (512 KiB; INITSVTOR is 0, the ITCM's
 *        Non-secure alias, so the vector table is found there).
 * MODEL  the model partition: the SSE SRAM at 0x3100_0000, 4 MiB (QEMU: `-device
 *        loader,file=<blob>,addr=0x31000000,force-raw=on`); on a part, its flash or MRAM.
 *
 * The RAM is split in two (the same 32 KiB for statics and stack on every board):
 * RAM    32 KiB at 0x30000000: .data, .bss and the stack (cortex-m-rt puts it at the top of this
 *        region, growing down; `paint-stack` measures its high-water mark). The statics are
 *        a few dozen bytes; the deepest stack measured is about 18 KiB (boot: blob check and
 *        model build).
 * ARENA  0x30008000, 480K: the rest of the DTCM's 512 KiB at its Secure alias. Nothing is linked here: the whole region is
 *        the policy's working memory (sfp_firmware::arena), so any blob whose arena fits runs
 *        without a rebuild; the host reads the room from `_sfp_arena_start`/`_sfp_arena_end`
 *        (sfp-harness refuses a blob that does not fit, naming the need and the room, before
 *        QEMU starts) and `sfp-export inspect` prints it per board.
 */
MEMORY
{
  FLASH : ORIGIN = 0x10000000, LENGTH = 512K
  MODEL : ORIGIN = 0x31000000, LENGTH = 4M
  RAM   : ORIGIN = 0x30000000, LENGTH = 32K
  ARENA : ORIGIN = 0x30008000, LENGTH = 480K
}

_model_start = ORIGIN(MODEL);
_model_end = ORIGIN(MODEL) + LENGTH(MODEL);

_sfp_ram_start = ORIGIN(RAM);
_sfp_ram_end = ORIGIN(RAM) + LENGTH(RAM);
_sfp_arena_start = ORIGIN(ARENA);
_sfp_arena_end = ORIGIN(ARENA) + LENGTH(ARENA);
ASSERT(_sfp_arena_start % 8 == 0, "the ARENA region must be 8-byte aligned");
ASSERT(ORIGIN(ARENA) >= ORIGIN(RAM) + LENGTH(RAM), "the ARENA region overlaps RAM");
