// A stand-in for Flamenco Manager's job compiler, to test a job compiler script under node.
//
//   node flamenco_recorder.js SCRIPT.js JOB.json
//
// JOB.json: {"name", "settings": {...}, "variables": {"blender": ..., ...} (optional)}.
// Prints one JSON object: {"jobType": {"name", "label", "settings"}, "tasks": [{"name",
// "type", "commands": [{"type", "parameters", "argv"}], "dependencies": [task names]}],
// "printed": [lines]}; a rejected job prints {"error": message} and exits 1.
//
// What it follows, from Flamenco's documentation and its bundled scripts: the script runs
// in strict mode with the globals `author`, `path`, `print` and `alert`; it defines
// `JOB_TYPE = {label, settings: [{key, type, subtype, default, required, ...}]}` and
// `compileJob(job)`. The job has `name`, `priority`, `created`, `settings`, `metadata` and
// `addTask(task)`; `author.Task(name, type)` gives a task with `addCommand(command)` and
// `addDependency(task)`; `author.Command(type, parameters)` a command. The job type's name
// is the file name with '_' as '-'. Settings missing from the job take their default (as
// the submitting add-on fills them); a missing required setting rejects the job. For the
// `blender-render` and `exec` commands the parameters are checked against the Worker's
// documented types and `argv` is the command line the Worker runs
// (`{exe} {exeArgs} {argsBefore} {blendfile} {args}` for blender-render), with
// `{variable}`s replaced from "variables" as the Manager does (unknown ones stay).
"use strict";

const fs = require("fs");
const nodePath = require("path");
const vm = require("vm");

const SETTING_TYPES = { string: "string", int32: "number", float: "number", bool: "boolean" };
const COMMAND_PARAMETERS = {
    "blender-render": { exe: "string", exeArgs: "string", argsBefore: "strings",
                        blendfile: "string", args: "strings" },
    "exec": { exe: "string", args: "strings" },
};

function fail(message) {
    throw new Error(message);
}

function flamencoPath() {
    const posix = nodePath.posix;
    return {
        join: function () { return posix.join.apply(null, arguments); },
        basename: function (p) { return posix.basename(p); },
        dirname: function (p) { return posix.dirname(p); },
        stem: function (p) { const base = posix.basename(p); return base.slice(0, base.length - posix.extname(base).length); },
    };
}

function makeAuthor() {
    return {
        Task: function (name, type) {
            if (typeof name !== "string" || typeof type !== "string") {
                fail("author.Task(name, type) takes two strings");
            }
            const task = { name: name, type: type, commands: [], dependencies: [] };
            task.addCommand = function (command) { task.commands.push(command); };
            task.addDependency = function (other) { task.dependencies.push(other); };
            return task;
        },
        Command: function (type, parameters) {
            if (typeof type !== "string" || typeof parameters !== "object") {
                fail("author.Command(type, parameters) takes a string and an object");
            }
            return { type: type, parameters: parameters };
        },
    };
}

function loadScript(file, printed) {
    const context = vm.createContext({
        author: makeAuthor(),
        path: flamencoPath(),
        print: function () { printed.push(Array.from(arguments).join(" ")); },
        alert: function () { printed.push("ALERT " + Array.from(arguments).join(" ")); },
    });
    vm.runInContext('"use strict";\n' + fs.readFileSync(file, "utf8"), context, { filename: file });
    const jobType = vm.runInContext("typeof JOB_TYPE === 'undefined' ? undefined : JOB_TYPE", context);
    const compileJob = vm.runInContext("typeof compileJob === 'undefined' ? undefined : compileJob", context);
    if (!jobType || !Array.isArray(jobType.settings) || typeof jobType.label !== "string") {
        fail("the script defines no JOB_TYPE = {label, settings: [...]}");
    }
    if (typeof compileJob !== "function") {
        fail("the script defines no compileJob(job) function");
    }
    return { jobType: jobType, compileJob: compileJob };
}

function jobSettings(jobType, given) {
    const settings = Object.assign({}, given);
    for (const setting of jobType.settings) {
        const expected = SETTING_TYPES[setting.type] || fail(`setting ${setting.key}: type ${setting.type}`);
        if (settings[setting.key] === undefined && setting.default !== undefined) {
            settings[setting.key] = setting.default;
        }
        const value = settings[setting.key];
        if (value === undefined || value === "") {
            if (setting.required) {
                fail(`job rejected: required setting ${setting.key} is missing`);
            }
            continue;
        }
        if (typeof value !== expected) {
            fail(`setting ${setting.key}: ${JSON.stringify(value)} is not ${setting.type}`);
        }
        if (setting.choices && setting.choices.indexOf(value) < 0) {
            fail(`setting ${setting.key}: ${value} is not one of ${setting.choices}`);
        }
    }
    return settings;
}

function expand(text, variables) {
    return text.replace(/\{(\w+)\}/g, function (whole, name) {
        return Object.prototype.hasOwnProperty.call(variables, name) ? variables[name] : whole;
    });
}

function checkParameters(command) {
    const spec = COMMAND_PARAMETERS[command.type];
    for (const key of Object.keys(spec || {})) {
        const value = command.parameters[key];
        const ok = value === undefined || (spec[key] === "strings"
            ? Array.isArray(value) && value.every(function (v) { return typeof v === "string"; })
            : typeof value === spec[key]);
        if (!ok) {
            fail(`${command.type}: parameter ${key} must be ${spec[key]}, got ${JSON.stringify(value)}`);
        }
    }
}

function commandLine(command, variables) {
    const p = command.parameters;
    const words = function (text) { return text ? text.split(/\s+/).filter(Boolean) : []; };
    let argv = null;
    if (command.type === "blender-render") {
        argv = [p.exe].concat(words(expand(p.exeArgs || "", variables)), p.argsBefore || [],
                              p.blendfile ? [p.blendfile] : [], p.args || []);
    } else if (command.type === "exec") {
        argv = [p.exe].concat(p.args || []);
    }
    return argv && argv.map(function (arg) { return expand(String(arg), variables); });
}

function record(task, added, variables) {
    return {
        name: task.name,
        type: task.type,
        commands: task.commands.map(function (command) {
            checkParameters(command);
            return { type: command.type, parameters: command.parameters,
                     argv: commandLine(command, variables) };
        }),
        dependencies: task.dependencies.map(function (dep) {
            return added.indexOf(dep) >= 0 ? dep.name : fail(`${task.name} depends on a task not in the job`);
        }),
    };
}

function main(argv) {
    const printed = [];
    const script = loadScript(argv[0], printed);
    const given = JSON.parse(fs.readFileSync(argv[1], "utf8"));
    const added = [];
    const job = {
        name: given.name || "job", priority: 50, created: new Date(), metadata: {},
        settings: jobSettings(script.jobType, given.settings || {}),
        addTask: function (task) { added.push(task); },
    };
    script.compileJob(job);
    const variables = given.variables || {};
    const name = nodePath.basename(argv[0], ".js").replace(/_/g, "-");
    return {
        jobType: { name: name, label: script.jobType.label, settings: script.jobType.settings },
        tasks: added.map(function (task) { return record(task, added, variables); }),
        printed: printed,
    };
}

try {
    process.stdout.write(JSON.stringify(main(process.argv.slice(2)), null, 1) + "\n");
} catch (err) {
    process.stdout.write(JSON.stringify({ error: err.message }) + "\n");
    process.exitCode = 1;
}
