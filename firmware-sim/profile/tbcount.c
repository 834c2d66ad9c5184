/*
 * A QEMU TCG plugin that counts the instructions each translation block executes, for
 * firmware-sim/profile/run. It declares the few plugin-API functions it calls itself (API
 * version 1, as QEMU 7.2 exports them), so it builds with gcc alone, without QEMU's headers.
 *
 * Output: one line per block, "<start address, hex> <instructions> <executions>", written to
 * $TB_OUT (default tb.txt) at exit and every 4M block executions (the harness may kill QEMU).
 */
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

typedef uint64_t qemu_plugin_id_t;
struct qemu_plugin_tb;
typedef struct {
    const char *target_name;
    int min, cur;
    bool system_emulation;
    union { struct { int smp_vcpus, max_vcpus; } system; };
} qemu_info_t;
enum qemu_plugin_cb_flags { QEMU_PLUGIN_CB_NO_REGS, QEMU_PLUGIN_CB_R_REGS, QEMU_PLUGIN_CB_RW_REGS };
typedef void (*qemu_plugin_vcpu_tb_trans_cb_t)(qemu_plugin_id_t id, struct qemu_plugin_tb *tb);
typedef void (*qemu_plugin_vcpu_udata_cb_t)(unsigned int vcpu_index, void *userdata);
typedef void (*qemu_plugin_udata_cb_t)(qemu_plugin_id_t id, void *userdata);
void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t id, qemu_plugin_vcpu_tb_trans_cb_t cb);
void qemu_plugin_register_vcpu_tb_exec_cb(struct qemu_plugin_tb *tb, qemu_plugin_vcpu_udata_cb_t cb,
                                          enum qemu_plugin_cb_flags flags, void *userdata);
size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb *tb);
uint64_t qemu_plugin_tb_vaddr(const struct qemu_plugin_tb *tb);
void qemu_plugin_register_atexit_cb(qemu_plugin_id_t id, qemu_plugin_udata_cb_t cb, void *userdata);

__attribute__((visibility("default"))) int qemu_plugin_version = 1;

typedef struct { uint64_t pc, n, count; } Block;
/* Open addressing on (start, length): a block retranslated with the same shape is one entry. */
#define CAPACITY (1u << 20)
static Block *blocks;
static uint64_t executions;

static void dump(qemu_plugin_id_t id, void *unused) {
    const char *path = getenv("TB_OUT") ? getenv("TB_OUT") : "tb.txt";
    char partial[4096];
    snprintf(partial, sizeof partial, "%s.partial", path);
    FILE *f = fopen(partial, "w");
    if (!f) return;
    for (unsigned i = 0; i < CAPACITY; i++)
        if (blocks[i].n) fprintf(f, "%llx %llu %llu\n", (unsigned long long)blocks[i].pc,
                                 (unsigned long long)blocks[i].n, (unsigned long long)blocks[i].count);
    fclose(f);
    rename(partial, path);
}

static void executed(unsigned int vcpu, void *block) {
    ((Block *)block)->count++;
    if ((++executions & ((1u << 22) - 1)) == 0) dump(0, NULL);
}

static void translated(qemu_plugin_id_t id, struct qemu_plugin_tb *tb) {
    uint64_t pc = qemu_plugin_tb_vaddr(tb), n = qemu_plugin_tb_n_insns(tb);
    uint64_t h = ((pc << 8 | (n & 0xff)) * 0x9e3779b97f4a7c15ull) >> 44;
    Block *b;
    for (;; h++) {
        b = &blocks[h & (CAPACITY - 1)];
        if (b->n == 0 || (b->pc == pc && b->n == n)) break;
    }
    b->pc = pc;
    b->n = n;
    qemu_plugin_register_vcpu_tb_exec_cb(tb, executed, QEMU_PLUGIN_CB_NO_REGS, b);
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info,
                                                               int argc, char **argv) {
    blocks = calloc(CAPACITY, sizeof *blocks);
    if (!blocks) return -1;
    qemu_plugin_register_vcpu_tb_trans_cb(id, translated);
    qemu_plugin_register_atexit_cb(id, dump, NULL);
    return 0;
}
