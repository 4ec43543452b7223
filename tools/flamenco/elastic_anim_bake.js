// SPDX-License-Identifier: GPL-3.0-or-later
//
// Elastic Anim bake: a Flamenco job type (a job compiler script for Flamenco Manager 3).
//
// Install: copy this file into the `scripts/` folder next to the `flamenco-manager`
// executable and restart the Manager; the job type is "elastic-anim-bake" (the file name).
//
// One task per .blend file, or, when `object_lists` is set, one task per object list of
// each file. Each task runs Blender on the Worker like the bundled render job does:
//
//   {blender} {blenderArgs} -b --disable-autoexec FILE --python BAKE_SCRIPT --
//       --save OUT.blend --summary OUT.bake.json [--object=NAME ...] [--zip ZIP]
//
// BAKE_SCRIPT is the checkout's tools/bake_blend.py as the Workers see it. The Worker's
// Blender needs the Elastic Anim extension installed, or `extension_zip` to install it from.
// Scripts stored in the .blend never run (--disable-autoexec, after {blenderArgs} so it
// wins over a -y there). The tasks of different files are independent; the object lists of
// one file run one after the other, each on the file the one before saved, so the file
// ends up with every list baked. Each task writes a JSON summary (objects, contacts,
// seconds, warnings, errors) next to the file it saves; a bake that fails exits non-zero
// and so fails its task.

const JOB_TYPE = {
    label: "Elastic Anim Bake",
    settings: [
        {
            key: "blendfile", type: "string", subtype: "file_path", required: true,
            description: "The .blend file to bake (set by the Blender add-on on submission)",
            visible: "web",
        },
        {
            key: "more_blendfiles", type: "string", default: "",
            description: "More .blend files to bake, one task each, separated by ';' or new "
                + "lines (paths the Workers can read)",
        },
        {
            key: "object_lists", type: "string", default: "",
            description: "Objects to bake, one task per list: names separated by ',', lists "
                + "by ';' (empty: every object with Elastic Anim enabled)",
        },
        {
            key: "output_dir", type: "string", subtype: "dir_path", default: "",
            eval: "str(Path(bpy.data.filepath).parent / 'baked')",
            description: "Folder for the baked .blend files and their .bake.json summaries "
                + "(empty: save each file in place)",
        },
        {
            key: "bake_script", type: "string", subtype: "file_path", required: true,
            description: "tools/bake_blend.py of the Elastic Anim checkout, as the Workers "
                + "see it (shared storage)",
        },
        {
            key: "extension_zip", type: "string", subtype: "file_path", default: "",
            description: "Extension zip the Workers install if their Blender does not have "
                + "Elastic Anim (empty: it must be installed)",
        },
    ],
};

// Blender's command line before the .blend file: background, no scripts from the file.
const BLENDER_ARGS_BEFORE = ["-b", "--disable-autoexec"];
const TASK_TYPE = "blender";
const SUMMARY_SUFFIX = ".bake.json";
const FILE_SEPARATOR = /[;\n]/;
const LIST_SEPARATOR = ";";
const NAME_SEPARATOR = ",";

function compileJob(job) {
    const settings = job.settings;
    const files = blendFiles(settings);
    const lists = objectLists(settings.object_lists);
    const saved = {};
    files.forEach(function (file, index) {
        const out = outputFile(settings, file);
        if (saved[out] !== undefined) {
            throw new Error(`${file} and ${saved[out]} would both be saved as ${out}`);
        }
        saved[out] = file;
        authorFileTasks(job, settings, file, out, lists, index + 1);
    });
    print(`elastic-anim-bake: ${files.length} file(s), ${lists.length} object list(s) each`);
}

// The .blend files: `blendfile`, then `more_blendfiles`, each once.
function blendFiles(settings) {
    const files = [];
    const more = splitTrimmed(settings.more_blendfiles || "", FILE_SEPARATOR);
    for (const file of [settings.blendfile].concat(more)) {
        if (file && files.indexOf(file) < 0) {
            files.push(file);
        }
    }
    if (files.length === 0) {
        throw new Error("no .blend file to bake: set blendfile");
    }
    return files;
}

// Object lists: [[]] (one task, the enabled objects) or one array of names per list.
function objectLists(text) {
    const lists = splitTrimmed(text || "", LIST_SEPARATOR)
        .map(function (list) { return splitTrimmed(list, NAME_SEPARATOR); })
        .filter(function (names) { return names.length > 0; });
    return lists.length > 0 ? lists : [[]];
}

function splitTrimmed(text, separator) {
    return String(text).split(separator)
        .map(function (part) { return part.trim(); })
        .filter(function (part) { return part.length > 0; });
}

function outputFile(settings, file) {
    return settings.output_dir ? path.join(settings.output_dir, path.basename(file)) : file;
}

// The tasks of one file: one per object list, each depending on the one before.
function authorFileTasks(job, settings, file, out, lists, fileNumber) {
    const stem = path.stem(file);
    let previous = null;
    lists.forEach(function (names, index) {
        const part = lists.length > 1 ? `.part${index + 1}` : "";
        const name = `bake-${fileNumber}-${stem}${part}`;
        const summary = path.join(path.dirname(out), path.stem(out) + part + SUMMARY_SUFFIX);
        const task = author.Task(name, TASK_TYPE);
        task.addCommand(bakeCommand(settings, previous ? out : file, out, summary, names));
        if (previous) {
            task.addDependency(previous);
        }
        job.addTask(task);
        previous = task;
    });
}

// blender-render runs `{exe} {exeArgs} {argsBefore} {blendfile} {args}`.
function bakeCommand(settings, file, out, summary, names) {
    let args = ["--python", settings.bake_script, "--", "--save", out, "--summary", summary];
    args = args.concat(names.map(function (name) { return `--object=${name}`; }));
    if (settings.extension_zip) {
        args = args.concat(["--zip", settings.extension_zip]);
    }
    return author.Command("blender-render", {
        exe: "{blender}",
        exeArgs: "{blenderArgs}",
        argsBefore: BLENDER_ARGS_BEFORE,
        blendfile: file,
        args: args,
    });
}
